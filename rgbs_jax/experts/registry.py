"""Task name -> scripted expert."""

from __future__ import annotations

from rgbs_jax.experts import cube_push, pick_place, rotate_cross
from rgbs_jax.experts.script import Script, ScriptedExpert

SCRIPTS: dict[str, Script] = {
    "pick_place": pick_place.SCRIPT,
    "cube_push": cube_push.SCRIPT,
    "rotate_cross": rotate_cross.SCRIPT,
}


def get_expert(env, **kwargs) -> ScriptedExpert:
    """The `ScriptedExpert` of `env`'s task (kwargs: ScriptedExpert options, e.g. ik_iters)."""
    name = env.config.task
    if name not in SCRIPTS:
        raise ValueError(f"no scripted expert for task {name!r}; known: {sorted(SCRIPTS)}")
    return ScriptedExpert(env, SCRIPTS[name], **kwargs)


def make_expert(env, **kwargs):
    """(init_fn(rng, env_state) -> expert_state, act_fn(expert_state, env_state) -> (expert_state,
    action (22,))): the task's expert as pure one-world functions (vmap over worlds)."""
    expert = get_expert(env, **kwargs)
    return expert.init, expert.act
