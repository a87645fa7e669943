"""Test-side names for the MuJoCo C expert check (the code lives in rgbs_jax.experts.mujoco_check)."""

from rgbs_jax.experts.mujoco_check import host_env, make_host_expert, run_mujoco_episode  # noqa: F401
