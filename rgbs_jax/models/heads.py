"""Policy heads, the part of a policy that turns the condition sequence g into actions: the registry.

Registered heads (`HEADS`): "dp" (diffusion U-Net, `diffusion.py`), "act" (ACT CVAE transformer,
`act.py`), "bc_mlp" (`bc_mlp.py`). `make_head(name, config)` builds one; `head_config(name,
**overrides)` builds its validated config with the paper defaults. What a head is (its `loss` /
`sample` interface and shapes), the base classes `Head` / `HeadConfig` and their validators are in
`rgbs_jax.models.head_base` (the base names are re-exported here).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rgbs_jax.models.act import ACTHead
from rgbs_jax.models.bc_mlp import BCMLPHead
from rgbs_jax.models.diffusion import DiffusionHead
from rgbs_jax.models.head_base import Array, Head, HeadConfig, Variables, masked_mean  # noqa: F401

# The registered heads, by name.
HEADS: dict[str, type[Head]] = {"dp": DiffusionHead, "act": ACTHead, "bc_mlp": BCMLPHead}


def head_names() -> tuple[str, ...]:
    """Names of the registered heads."""
    return tuple(HEADS)


def head_class(name: str) -> type[Head]:
    if name not in HEADS:
        raise ValueError(f"unknown head name={name!r}; registered: {sorted(HEADS)}")
    return HEADS[name]


def head_config(name: str, **overrides) -> HeadConfig:
    """The validated config of head `name` with paper defaults, fields overridden by `overrides`."""
    return head_class(name).config_cls(**overrides)


def head_config_from_dict(name: str, d: Mapping[str, Any]) -> HeadConfig:
    return head_class(name).config_cls.from_dict(d)


def make_head(name: str, config: HeadConfig | None = None) -> Head:
    """Build head `name` ("dp", "act", "bc_mlp") from its config (paper defaults if None)."""
    return head_class(name)(config)
