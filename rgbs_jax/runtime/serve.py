"""Serves an exported policy over a websocket with msgpack (openpi's protocol).

    python -m rgbs_jax.runtime.serve --policy policy.rgbs --calibration calibration.json
        [--host 0.0.0.0] [--port 8000] [--arm-unit deg] [--saliency-width constant] [--seed 0]

The policy runs where the accelerator is; the robot computer needs only `websockets`, `msgpack`
and `numpy` (`rgbs_jax.runtime.client`, or openpi's `openpi_client.WebsocketClientPolicy`). On
connecting, a client receives the server's metadata; then each binary message it sends is one
observation (what `RuntimePolicy.act` takes, module docstring of `rgbs_jax.runtime.client`) and
the reply is that observation's action chunk:

    {"arm": (n, 6) arm_unit, "hand": (n, 16) LEAP motors, "actions": (n, 22) [arm, hand],
     "q": (n, 22) rad (model convention), "timestamps": (n,) s, "saliency": (T_o, C, s, s),
     "server_timing": {"infer_ms", "prev_total_ms"}}

Each connection is a `RuntimePolicy.session` of the loaded policy: its own observation history
and sampling key (from --seed), so a connection gives exactly the actions of an in-process
`RuntimePolicy` with that seed fed the same observations (tests/runtime/test_runtime_serve.py).
A refused observation (bad shape, NaN, joint out of range, ...) or a non-finite action is answered
with a text frame holding the error (the connection stays open, its history as before the
observation); any other failure sends the traceback and closes the connection with code 1011, as
openpi's server does. GET /healthz answers 200 (a load balancer's or a launcher's probe).
Predictions run one at a time in a worker thread, so the event loop keeps answering pings.
"""

from __future__ import annotations

import argparse
import asyncio
import http
import logging
import sys
import threading
import time
import traceback
from collections.abc import Mapping
from typing import Any

import numpy as np

from rgbs_jax.runtime.client import packb, unpackb
from rgbs_jax.runtime.policy import NonFiniteActionError, RuntimePolicy

_log = logging.getLogger(__name__)
CONTROL_KEYS = ("reset", "key")


def metadata(policy: RuntimePolicy) -> dict:
    """What a client receives on connecting: the artifact's interface and conventions."""
    m = policy.manifest
    return {
        "format": "rgbs_jax.policy_server",
        "task": m["task"],
        "head": m["head"],
        "fusion": m["fusion"],
        "checksum": m["checksum"],
        "camera_names": list(policy.camera_names),
        "image_sizes": {
            n: [int(policy.calibration[n].height), int(policy.calibration[n].width)] for n in policy.camera_names
        },
        "joint_names": list(m["joint_names"]),
        "tactile_node_names": list(policy.tactile_node_names),
        "arm_unit": policy.arm_unit,
        "obs_horizon": policy.obs_horizon,
        "n_action_steps": policy.n_action_steps,
        "control_hz": policy.control_hz,
        "sampler": m["sampler"],
        "streaming": policy.streaming,
    }


def chunk_reply(policy: RuntimePolicy, observation: Mapping[str, Any]) -> dict:
    """One request on a connection's session: control entries ("reset", "key") applied, then
    `act`; the reply map (module docstring)."""
    if not isinstance(observation, Mapping):
        raise TypeError(f"a request must be a map (the observation), got {type(observation).__name__}")
    obs = {k: v for k, v in observation.items() if k not in CONTROL_KEYS}
    if observation.get("reset"):
        policy.reset()
    key = observation.get("key")
    chunk = policy.act(obs, key=None if key is None else np.asarray(key))
    return {
        "arm": chunk.arm,
        "hand": chunk.hand,
        "actions": np.concatenate([chunk.arm, chunk.hand], -1),
        "q": chunk.q,
        "timestamps": chunk.timestamps,
        "saliency": np.asarray(policy.last_saliency, np.float32),
    }


class PolicyServer:
    """A websocket server of one loaded `RuntimePolicy` (module docstring).

    Args:
      policy: the loaded policy; each connection gets `policy.session()`.
      host, port: where to listen (port 0: any free port, `port` is set once started).
    """

    def __init__(self, policy: RuntimePolicy, host: str = "0.0.0.0", port: int = 8000):
        self.policy = policy
        self.host, self.port = host, port
        self._metadata = packb(metadata(policy))
        self._lock = threading.Lock()  # one prediction at a time (one accelerator)
        self._server = None
        self._loop = None
        self.started = threading.Event()

    def serve_forever(self) -> None:
        asyncio.run(self.run())

    async def run(self) -> None:
        from websockets.asyncio.server import serve  # pylint: disable=import-outside-toplevel

        self._loop = asyncio.get_running_loop()
        async with serve(
            self._handler, self.host, self.port, compression=None, max_size=None, process_request=_health_check
        ) as server:
            self._server = server
            self.port = server.sockets[0].getsockname()[1]
            _log.info("serving %s on ws://%s:%d", self.policy.manifest["task"], self.host, self.port)
            self.started.set()
            await server.serve_forever()

    def shutdown(self) -> None:
        """Stops `run` / `serve_forever` (from another thread)."""
        if self._server is not None and self._loop is not None:
            self._loop.call_soon_threadsafe(self._server.close)

    def _infer(self, session: RuntimePolicy, observation) -> dict:
        with self._lock:
            return chunk_reply(session, observation)

    async def _handler(self, websocket) -> None:
        import websockets  # pylint: disable=import-outside-toplevel
        from websockets.frames import CloseCode  # pylint: disable=import-outside-toplevel

        session = self.policy.session()
        await websocket.send(self._metadata)
        prev_total = None
        while True:
            try:
                message = await websocket.recv()
            except websockets.ConnectionClosed:
                return
            start = time.monotonic()
            try:
                if isinstance(message, str):
                    raise TypeError("requests must be binary msgpack frames, got a text frame")
                observation = unpackb(message)
                t0 = time.monotonic()
                reply = await asyncio.to_thread(self._infer, session, observation)
                reply["server_timing"] = {"infer_ms": (time.monotonic() - t0) * 1000.0}
                if prev_total is not None:
                    reply["server_timing"]["prev_total_ms"] = prev_total * 1000.0
                await websocket.send(packb(reply))
                prev_total = time.monotonic() - start
            except websockets.ConnectionClosed:
                return
            except (ValueError, TypeError, NonFiniteActionError) as e:  # a refused observation
                await websocket.send(f"{type(e).__name__}: {e}")
            except Exception:  # noqa: BLE001  openpi's behaviour: the traceback, then close
                await websocket.send(traceback.format_exc())
                await websocket.close(
                    code=CloseCode.INTERNAL_ERROR, reason="internal server error; traceback in the previous frame"
                )
                return


def _health_check(connection, request):
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.runtime.serve", description=__doc__.split("\n")[0])
    p.add_argument("--policy", required=True, help="the artifact (python -m rgbs_jax.export)")
    p.add_argument("--calibration", required=True, help="calibration JSON (docs/deploy.md)")
    p.add_argument("--host", default="0.0.0.0")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--arm-unit", choices=("deg", "rad"), default="deg")
    p.add_argument("--saliency-width", choices=("constant", "force"), default="constant")
    p.add_argument("--seed", type=int, default=0, help="seed of each connection's sampling key")
    p.add_argument("--no-streaming", dest="streaming", action="store_false", default=None)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    policy = RuntimePolicy(
        a.policy,
        a.calibration,
        arm_unit=a.arm_unit,
        saliency_width=a.saliency_width,
        seed=a.seed,
        streaming=a.streaming,
    )
    server = PolicyServer(policy, a.host, a.port)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
