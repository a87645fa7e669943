"""The policy server (`rgbs_jax.runtime.serve`, openpi's websocket + msgpack protocol): a short
closed-loop episode on MuJoCo C physics driven through the server gets exactly the actions of the
in-process `RuntimePolicy`; errors, reset, the health check and the JAX-free client."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import urllib.request

import mujoco
import numpy as np
import pytest

pytest.importorskip("websockets", reason="the policy server needs websockets (pip install '.[serve]')")
pytest.importorskip("msgpack", reason="the policy server needs msgpack (pip install '.[serve]')")

from test_runtime_roundtrip import NATIVE_H, NATIVE_W, _calibration_from_sim, _leap_by_name, _sim_scene  # noqa: E402

SEED, N_EXECUTE, STEPS, SUBSTEPS = 3, 2, 6, 25  # 6 control steps at 20 Hz: 3 predictions


@pytest.fixture(scope="module")
def served(exported):
    from rgbs_jax.runtime import RuntimePolicy
    from rgbs_jax.runtime.serve import PolicyServer

    cams, _ = _sim_scene(exported, [exported.home])
    calib = _calibration_from_sim(cams)
    policy = RuntimePolicy(exported.path, calib, arm_unit="deg", seed=SEED)
    server = PolicyServer(policy, "127.0.0.1", 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    assert server.started.wait(60), "the server did not start"
    yield server, calib
    server.shutdown()
    thread.join(10)


def _episode(exported, infer, rs):
    """Closed loop on MuJoCo C: each observation is the simulated robot's joints (xArm degrees,
    LEAP motors) with seeded camera frames and tactile readings; the first N_EXECUTE actions of
    each chunk drive the physics. Returns the chunks (n, 22) rad predicted."""
    m = exported.mj_model
    d = mujoco.MjData(m)
    from rgbs_jax.sim.model import home_qpos

    d.qpos[:] = home_qpos(m)
    d.ctrl[:] = exported.home
    mujoco.mj_forward(m, d)
    chunks, queue = [], []
    for t in range(STEPS):
        q = d.qpos[:22].copy()
        tactile = rs.uniform(0.0, 3.0, 44) * (rs.uniform(size=44) < 0.4)
        obs = {
            "images": {n: rs.integers(0, 256, (NATIVE_H, NATIVE_W, 3), dtype=np.uint8) for n in ("front", "side")},
            "arm": np.rad2deg(q[:6]),
            "hand": _leap_by_name(q[6:]),
            "tactile": tactile,
            "timestamp": t / 20,
        }
        if not queue:
            chunk = np.asarray(infer(obs, t == 0), np.float64)
            chunks.append(chunk)
            queue = list(chunk[:N_EXECUTE])
        d.ctrl[:] = queue.pop(0)
        for _ in range(SUBSTEPS):
            mujoco.mj_step(m, d)
    return chunks


def test_served_episode_gives_the_in_process_actions(exported, served):
    from rgbs_jax.runtime.client import PolicyClient

    server, calib = served
    local = server.policy.session(SEED)  # in-process: the loaded policy called directly
    want = _episode(exported, lambda obs, first: local.act(obs).q, np.random.default_rng(0))
    replies = []
    with PolicyClient(f"ws://127.0.0.1:{server.port}") as client:
        meta = client.metadata
        assert meta["camera_names"] == ["front", "side"] and meta["arm_unit"] == "deg"
        assert meta["image_sizes"] == {"front": [NATIVE_H, NATIVE_W], "side": [NATIVE_H, NATIVE_W]}
        assert meta["obs_horizon"] == exported.config.obs_horizon
        assert meta["checksum"] == exported.manifest["checksum"]

        def remote(obs, first):
            if first:
                client.reset()
            replies.append(client.infer(obs))
            return replies[-1]["q"]

        got = _episode(exported, remote, np.random.default_rng(0))
        # a second episode on the same connection after reset: the key goes on advancing, as
        # in-process after `reset()`
        local.reset()
        want2 = _episode(exported, lambda obs, first: local.act(obs).q, np.random.default_rng(1))
        got2 = _episode(exported, remote, np.random.default_rng(1))
    assert len(got) == len(want) == 3
    for g, w in zip(got + got2, want + want2):  # same bytes in, same compiled function: exact
        np.testing.assert_array_equal(g, w)
    assert np.abs(got[1] - got[0]).max() > 1e-3  # the episode's observations matter
    r = replies[-1]
    n = exported.config.n_action_steps
    assert r["arm"].shape == (n, 6) and r["hand"].shape == (n, 16) and r["actions"].shape == (n, 22)
    np.testing.assert_array_equal(r["actions"], np.concatenate([r["arm"], r["hand"]], -1))
    np.testing.assert_allclose(r["arm"], np.rad2deg(r["q"][:, :6]))
    np.testing.assert_allclose(r["timestamps"], (STEPS - 2) / 20 + np.arange(n) / 20)
    assert r["saliency"].shape == tuple(exported.manifest["outputs"]["saliency"])
    assert r["server_timing"]["infer_ms"] > 0 and "prev_total_ms" in r["server_timing"]


def test_refused_observation_keeps_the_connection(exported, served):
    from rgbs_jax.runtime.client import PolicyClient, ServerError

    server, _ = served
    rs = np.random.default_rng(2)
    obs = {
        "images": {n: rs.integers(0, 256, (NATIVE_H, NATIVE_W, 3), dtype=np.uint8) for n in ("front", "side")},
        "arm": np.rad2deg(exported.home[:6]),
        "hand": _leap_by_name(exported.home[6:]),
        "tactile": np.zeros(44),
    }
    with PolicyClient(f"127.0.0.1:{server.port}") as client:
        with pytest.raises(ServerError, match=r"observation\['tactile'\] has a non-finite value nan at index 5"):
            client.infer(dict(obs, tactile=np.where(np.arange(44) == 5, np.nan, 0.0)))
        with pytest.raises(ServerError, match=r"observation\['hand'\]"):
            client.infer(dict(obs, hand=exported.home[6:]))  # sim convention: not LEAP's + pi
        key = np.array([0, 9], np.uint32)
        a = client.infer(dict(obs, key=key))["q"]
        b = client.infer(dict(obs, key=key, reset=True))["q"]  # after reset: the same history
        np.testing.assert_array_equal(a, b)
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=10) as r:
        assert r.status == 200 and r.read() == b"OK\n"


def test_client_needs_no_jax(served):
    """client.py, loaded alone by path with jax unimportable, connects and reads the metadata."""
    server, _ = served
    import rgbs_jax.runtime.client as client_mod

    code = (
        "import sys, importlib.util; sys.modules['jax'] = None; sys.modules['rgbs_jax'] = None\n"
        f"spec = importlib.util.spec_from_file_location('client', {client_mod.__file__!r})\n"
        "c = importlib.util.module_from_spec(spec); spec.loader.exec_module(c)\n"
        f"p = c.PolicyClient('ws://127.0.0.1:{server.port}'); print(p.metadata['task']); p.close()\n"
        "bad = [m for m in ('jax', 'flax', 'mujoco') if sys.modules.get(m) is not None]\n"
        "assert not bad, bad"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        check=True,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": ""},
    )
    assert out.stdout.strip() == "pick_place"


def test_openpi_client_talks_to_the_server(exported, served):
    """openpi's own client (`openpi_client.WebsocketClientPolicy`) gets the same chunk."""
    wcp = pytest.importorskip(
        "openpi_client.websocket_client_policy",
        reason="openpi-client is not installed (optional check of the protocol)",
    )
    from rgbs_jax.runtime.client import PolicyClient

    server, _ = served
    rs = np.random.default_rng(5)
    obs = {
        "images": {n: rs.integers(0, 256, (NATIVE_H, NATIVE_W, 3), dtype=np.uint8) for n in ("front", "side")},
        "arm": np.rad2deg(exported.home[:6]),
        "hand": _leap_by_name(exported.home[6:]),
        "tactile": rs.uniform(0, 2, 44),
        "timestamp": 1.0,
        "key": np.array([1, 2], np.uint32),
    }
    theirs = wcp.WebsocketClientPolicy("127.0.0.1", server.port)
    assert theirs.get_server_metadata()["task"] == "pick_place"
    got = theirs.infer(obs)
    with PolicyClient(f"127.0.0.1:{server.port}") as ours:
        want = ours.infer(obs)
    np.testing.assert_array_equal(got["actions"], want["actions"])
    np.testing.assert_array_equal(got["timestamps"], want["timestamps"])
