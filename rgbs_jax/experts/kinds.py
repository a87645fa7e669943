"""The expert kinds and which tasks have a touch-correcting expert (light: no JAX, so that
`rgbs_jax.config` can resolve them). The experts themselves are in `rgbs_jax.experts.registry`."""

from __future__ import annotations

EXPERTS = ("touch", "perfect")
TOUCH_EXPERT_TASKS = ("pick_place", "rotate_cross")  # tasks whose "touch" expert exists (cube_push runs "perfect")
DEFAULT_NOISE_SHARE = 0.5


def effective_expert(task: str, expert: str) -> str:
    """The expert kind that `task` really runs for the requested `expert` ("touch" | "perfect")."""
    if expert not in EXPERTS:
        raise ValueError(f"expert must be one of {list(EXPERTS)}, got {expert!r}")
    return "touch" if expert == "touch" and task in TOUCH_EXPERT_TASKS else "perfect"


def expert_suffix(expert: str, noise_share: float = DEFAULT_NOISE_SHARE) -> str:
    """Dataset-name suffix of an (effective) expert: "" for perfect (the names datasets had before
    the touch expert), "_touch" for touch at the default noise share, "_touch<share %>" else."""
    if expert == "perfect":
        return ""
    if expert != "touch":
        raise ValueError(f"expert must be one of {list(EXPERTS)}, got {expert!r}")
    share = float(noise_share)
    return "_touch" if share == DEFAULT_NOISE_SHARE else f"_touch{round(100 * share):d}"
