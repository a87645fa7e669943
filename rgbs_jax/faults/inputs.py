"""Bad runtime inputs to `runtime.load(...).act(...)` (see the package docstring).

Each case is one observation (or a policy with a poisoned weight) given to the runtime of a policy
exported by the workspace's tiny training run. A case passes if the runtime refuses it with an
exception whose message names the field, or handles it as documented (small negative tactile
offsets are clipped, with a warning), and in no case returns a non-finite action. A refused
observation must also leave the observation history as it was.
"""

from __future__ import annotations

import logging
import math
import random
import time

import numpy as np

from envs.robot.constants import NUM_ARM_JOINTS, NUM_HAND_JOINTS, NUM_TACTILE_NODES
from rgbs_jax.faults import GroupResult, Outcome
from rgbs_jax.faults.workspace import Workspace

W, H = 96, 72


def _obs(rs, **over):
    obs = {
        "images": {n: rs.integers(0, 256, (H, W, 3), dtype=np.uint8) for n in ("front", "side")},
        "arm": np.zeros(NUM_ARM_JOINTS),
        "hand": np.full(NUM_HAND_JOINTS, math.pi),
        "tactile": np.zeros(NUM_TACTILE_NODES),
    }
    obs.update(over)
    return obs


def _img(**kw):
    rs = np.random.default_rng(1)
    imgs = {n: rs.integers(0, 256, (H, W, 3), dtype=np.uint8) for n in ("front", "side")}
    imgs.update(kw)
    return imgs


def bad_inputs(ws: Workspace, rng: random.Random) -> GroupResult:
    from rgbs_jax import runtime
    from rgbs_jax.faults.damage import _calibration

    t0 = time.perf_counter()
    run = ws.ensure_run("artifact", steps=ws.save_every, export=True)
    rt = runtime.load(run / "policy.rgbs", _calibration(), arm_unit="deg")
    rs = np.random.default_rng(0)
    tact = np.zeros(NUM_TACTILE_NODES)
    cases = [  # (case, observation, field the message must name or None if it must be accepted)
        ("image of the wrong size", _obs(rs, images=_img(side=np.zeros((H + 8, W, 3), np.uint8))), "side"),
        ("image transposed (W, H)", _obs(rs, images=_img(front=np.zeros((W, H, 3), np.uint8))), "front"),
        ("float image", _obs(rs, images=_img(side=np.zeros((H, W, 3), np.float32))), "side"),
        ("grayscale image", _obs(rs, images=_img(front=np.zeros((H, W), np.uint8))), "front"),
        ("RGBA image", _obs(rs, images=_img(front=np.zeros((H, W, 4), np.uint8))), "front"),
        ("a camera missing", _obs(rs, images={"front": _img()["front"]}), "images"),
        ("an unknown camera", _obs(rs, images={**_img(), "wrist": _img()["front"]}), "images"),
        ("NaN in arm", _obs(rs, arm=np.r_[0, np.nan, 0, 0, 0, 0]), "arm"),
        ("inf in hand", _obs(rs, hand=np.r_[np.full(15, math.pi), np.inf]), "hand"),
        ("NaN in tactile", _obs(rs, tactile=np.r_[np.zeros(43), np.nan]), "tactile"),
        ("arm in degrees read as radians (arm_unit='rad')", "rad", "arm"),
        ("hand without LEAP's +pi offset", _obs(rs, hand=np.full(16, math.pi) - math.pi - 1.0), "hand"),
        ("arm of 7 joints", _obs(rs, arm=np.zeros(7)), "arm"),
        ("tactile of 32 taxels", _obs(rs, tactile=np.zeros(32)), "tactile"),
        ("tactile -50 N", _obs(rs, tactile=np.r_[tact[:5], -50.0, tact[6:]]), "tactile"),
        ("tactile 1e6 N (wrong unit)", _obs(rs, tactile=np.r_[tact[:7], 1e6, tact[8:]]), "tactile"),
        ("tactile given as strings", _obs(rs, tactile=["0"] * 43 + ["x"]), "tactile"),
        ("no tactile key", {k: v for k, v in _obs(rs).items() if k != "tactile"}, "tactile"),
        ("observation not a dict", [1, 2, 3], "observation"),
        ("tactile -0.1 N offset (clipped, warned)", _obs(rs, tactile=np.r_[tact[:3], -0.1, tact[4:]]), None),
        ("good observation", _obs(rs), None),
    ]
    outcomes = []
    for case, obs, field in cases:
        policy = rt
        if obs == "rad":  # xArm degrees given to a runtime told they are radians
            policy = runtime.load(run / "policy.rgbs", _calibration(), arm_unit="rad")
            obs = _obs(rs, arm=np.r_[0.0, 20.0, -40.0, 0.0, 30.0, 0.0])
        before = [id(x) for x in policy.history._steps]  # pylint: disable=protected-access
        warned = []
        handler = logging.Handler()
        handler.emit = lambda r: warned.append(r.getMessage())
        logging.getLogger("rgbs_jax.runtime.policy").addHandler(handler)
        try:
            chunk = policy.act(obs, key=np.zeros(2, np.uint32))
        except Exception as e:  # noqa: BLE001  the refusal and its message are what is measured
            msg = f"{type(e).__name__}: {e}"
            kept = [id(x) for x in policy.history._steps] == before  # pylint: disable=protected-access
            ok = field is not None and field in str(e) and kept
            outcomes.append(
                Outcome(f"runtime: {case}", ok, f"refused: {msg[:200]}" + ("" if kept else "; the history CHANGED"))
            )
            continue
        finally:
            logging.getLogger("rgbs_jax.runtime.policy").removeHandler(handler)
        finite = bool(np.isfinite(chunk.q).all() and np.isfinite(chunk.arm).all() and np.isfinite(chunk.hand).all())
        ok = field is None and finite and ("clipped" not in case or any("clipped" in w for w in warned))
        outcomes.append(
            Outcome(
                f"runtime: {case}",
                ok,
                f"accepted: {len(chunk)} actions, {'finite' if finite else 'NON-FINITE'}; warnings {warned[:1]}",
            )
        )
    # a NaN produced inside the policy: one weight poisoned
    poisoned = runtime.load(run / "policy.rgbs", _calibration())
    k = sorted(poisoned._weights)[0]  # pylint: disable=protected-access
    w = np.array(poisoned._weights[k])  # pylint: disable=protected-access
    w.reshape(-1)[0] = np.nan
    poisoned._weights = {**poisoned._weights, k: w}  # pylint: disable=protected-access
    try:
        chunk = poisoned.act(_obs(rs), key=np.zeros(2, np.uint32))
        outcomes.append(
            Outcome(
                "runtime: NaN inside the policy",
                bool(np.isfinite(chunk.q).all()),
                "returned an action" + ("" if np.isfinite(chunk.q).all() else " that is NON-FINITE"),
            )
        )
    except runtime.NonFiniteActionError as e:
        outcomes.append(Outcome("runtime: NaN inside the policy", True, f"refused: {str(e)[:200]}"))
    except Exception as e:  # noqa: BLE001
        outcomes.append(Outcome("runtime: NaN inside the policy", False, f"{type(e).__name__}: {e}"[:200]))
    refused = sum("refused" in o.detail for o in outcomes)
    return GroupResult(
        "inputs",
        "bad inputs to `runtime.load(...).act(...)`",
        outcomes,
        lost=f"no NaN action returned; {refused} refused naming the field, "
        f"{len(outcomes) - refused} accepted as documented",
        checked="image sizes / dtypes / channels, cameras, NaN / inf, units, joint ranges, tactile range, "
        "shapes, types, a poisoned weight",
        seconds=time.perf_counter() - t0,
    )
