"""Task name -> scripted expert, in two kinds.

- "perfect": the waypoint program aimed at the object's true initial pose, a few mm of noise, no
  correction (the expert every dataset was collected with before issue 33).
- "touch": the same program aimed at an estimate of the pose that is DART-style noisy on a share
  of the episodes (`noise_share`), which corrects its grasp from the tactile readings and joint
  angles alone (`Script.correct`): it stands in for a teleoperator's contact-rich corrections. With
  `blind=True` the estimate is fixed at the centre of the demonstration range (the blind ceiling).
  Tasks without a touch expert (`TOUCH_SCRIPTS`; cube_push) resolve "touch" to "perfect"
  (`effective_expert`), so their datasets and runs are unchanged.
"""

from __future__ import annotations

from rgbs_jax.experts import cube_push, pick_place, rotate_cross
from rgbs_jax.experts.kinds import DEFAULT_NOISE_SHARE, EXPERTS, TOUCH_EXPERT_TASKS, effective_expert  # noqa: F401
from rgbs_jax.experts.script import Script, ScriptedExpert

SCRIPTS: dict[str, Script] = {
    "pick_place": pick_place.SCRIPT,
    "cube_push": cube_push.SCRIPT,
    "rotate_cross": rotate_cross.SCRIPT,
}
# task -> (noise_share, blind_at (x, y) or None) -> the touch-correcting Script
TOUCH_SCRIPTS = {
    "pick_place": lambda noise_share, blind_at: pick_place.make_touch_script(noise_share=noise_share, blind=blind_at),
    "rotate_cross": lambda noise_share, blind_at: rotate_cross.make_touch_script(
        noise_share=noise_share, blind=blind_at
    ),
}
assert set(TOUCH_SCRIPTS) == set(TOUCH_EXPERT_TASKS), "kinds.TOUCH_EXPERT_TASKS is out of date"


def get_script(
    task, expert: str = "perfect", *, noise_share: float = DEFAULT_NOISE_SHARE, blind: bool = False
) -> Script:
    """The `Script` of `task` for the `expert` kind (see the module docstring)."""
    if task not in SCRIPTS:
        raise ValueError(f"no scripted expert for task {task!r}; known: {sorted(SCRIPTS)}")
    kind = effective_expert(task, expert)
    if blind and kind != "touch":
        raise ValueError(
            f"blind=True needs a touch-correcting expert; task {task!r} has none "
            f"(touch experts: {sorted(TOUCH_SCRIPTS)})"
        )
    if kind == "perfect":
        return SCRIPTS[task]
    from envs.tasks import get_task  # pylint: disable=import-outside-toplevel

    spec = get_task(task)
    centre = tuple(0.5 * (lo + hi) for lo, hi in zip(spec.demo_low, spec.demo_high))
    return TOUCH_SCRIPTS[task](noise_share, centre if blind else None)


def get_expert(
    env, expert: str = "perfect", *, noise_share: float = DEFAULT_NOISE_SHARE, blind: bool = False, **kwargs
) -> ScriptedExpert:
    """The `ScriptedExpert` of `env`'s task (kwargs: ScriptedExpert options, e.g. ik_iters)."""
    script = get_script(env.config.task, expert, noise_share=noise_share, blind=blind)
    return ScriptedExpert(env, script, **kwargs)


def make_expert(env, expert: str = "perfect", **kwargs):
    """(init_fn(rng, env_state) -> expert_state, act_fn(expert_state, env_state) -> (expert_state,
    action (22,))): the task's expert as pure one-world functions (vmap over worlds). A touch
    expert's act_fn reads `env_state.obs["tactile"]`."""
    e = get_expert(env, expert, **kwargs)
    return e.init, e.act
