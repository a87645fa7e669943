"""Task registry: `TASKS[name]` is a `TaskSpec`; `get_task(name)` refuses unknown names."""

from envs.tasks.base import OCCLUSION_FRACTION, TaskSpec
from envs.tasks.cube_push import TASK as _CUBE_PUSH
from envs.tasks.pick_place import TASK as _PICK_PLACE
from envs.tasks.rotate_cross import TASK as _ROTATE_CROSS

TASKS: dict[str, TaskSpec] = {t.name: t for t in (_PICK_PLACE, _CUBE_PUSH, _ROTATE_CROSS)}


def get_task(name: str) -> TaskSpec:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; known tasks: {sorted(TASKS)}")
    return TASKS[name]


__all__ = ["TASKS", "TaskSpec", "get_task", "OCCLUSION_FRACTION"]
