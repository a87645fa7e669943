"""Scripted experts (the paper's teleoperated demonstrations are replaced by scripted ones).

`make_expert(env) -> (init_fn, act_fn)`: pure one-world functions,
  init_fn(rng, env_state) -> expert_state
  act_fn(expert_state, env_state) -> (expert_state, action (22,))
to vmap over worlds inside a scan-of-vmap rollout (`rollout.ExpertRunner`). Two kinds
(`kinds`, `registry`): "perfect" aims at the true pose; "touch" (pick_place and rotate_cross; the
default for collection) aims at a noisy estimate and corrects from the tactile readings and joint
angles: pick_place re-grasps, rotate_cross re-lands and re-sweeps (its act_fn reads
`env_state.obs["tactile"]`). Modules: `ik` (DLS inverse kinematics of the palm),
`script` (the waypoint phase machine shared by all tasks, with touch corrections), `touch` (what
touch tells the experts), one module per task with its waypoints (`pick_place`, `cube_push`,
`rotate_cross`), `registry`, `rollout` (batched seeded expert rollouts), `evaluate`
(success-rate CLI, `--blind` ceiling), `mujoco_check` (the same on MuJoCo C), `calibrate`
(pick_place's grasp map). Collection into a dataset is `rgbs_jax.collect`.
"""

import importlib

# Loaded on first use, so that the light `rgbs_jax.experts.kinds` (read by `rgbs_jax.config`)
# does not pull in the experts' kinematics.
_LAZY = {
    "SCRIPTS": "registry",
    "get_expert": "registry",
    "make_expert": "registry",
    "ExpertState": "script",
    "Plan": "script",
    "Script": "script",
    "ScriptedExpert": "script",
}

__all__ = ["SCRIPTS", "get_expert", "make_expert", "ExpertState", "Plan", "Script", "ScriptedExpert"]


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f"rgbs_jax.experts.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'rgbs_jax.experts' has no attribute {name!r}")
