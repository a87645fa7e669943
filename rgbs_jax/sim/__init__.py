"""The MJX (MuJoCo Warp) world: batched pure reset/step, cameras, rendering, occlusion, touch; the
physics on MuJoCo Warp or, on a CPU, MuJoCo C (`EnvConfig.physics`, `rgbs_jax.sim.cphysics`)."""

import os as _os

try:  # Warp prints a banner and a line per compiled kernel; keep the CLI and tests readable.
    import warp as _warp

    if _os.environ.get("RGBS_WARP_VERBOSE", "0") != "1":
        _warp.config.quiet = True
        _warp.config.log_level = getattr(_warp, "LOG_WARNING", 30)
except ImportError:  # pragma: no cover - warp is a hard dependency through mujoco-mjx[warp]
    pass

from rgbs_jax.sim.env import CONTROL_HZ, Env, EnvConfig, EnvState, make_env, rollout  # noqa: E402

__all__ = ["CONTROL_HZ", "Env", "EnvConfig", "EnvState", "make_env", "rollout"]
