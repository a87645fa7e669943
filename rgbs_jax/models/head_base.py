"""The base of every policy head: `HeadConfig`, `Head` (the interface and its input checks), the
validators head configs use, and `masked_mean`.

A head is a small Python object (static: it is never traced) that owns a Flax module and two pure
functions on its variables pytree:

    loss(variables, g, actions, rng, train=True, *, proprio=None, action_is_pad=None)
        -> (scalar loss, metrics dict of scalars)
    sample(variables, g, rng, *, proprio=None) -> actions (B, horizon, action_dim)

with

    g:             (B, T_o, D_g) float, one fused condition token per observation step
    actions:       (B, horizon, action_dim) float, normalized; the window starts at the first
                   observation step (see `rgbs_jax.policy` for the slicing convention)
    proprio:       (B, T_o, P) float, normalized proprioception (used by ACT's state tokens;
                   the other heads ignore it)
    action_is_pad: (B, horizon) bool, True where the action was padded past an episode's end
                   (excluded from the loss); None means no padding

The heads (`diffusion.py`, `act.py`, `bc_mlp.py`) import this module; the registry of heads is
`rgbs_jax.models.heads`.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from rgbs_jax.serialize import jsonable

Array = jax.Array
Variables = Mapping[str, Any]


@dataclasses.dataclass(frozen=True)
class HeadConfig:
    """Fields every head config has; subclasses add their own and validate in __post_init__."""

    action_dim: int = rc.NUM_JOINTS
    horizon: int = 1

    def __post_init__(self):
        check_positive_int(self, "action_dim")
        check_positive_int(self, "horizon")

    def to_dict(self) -> dict:
        """JSON-ready dict (tuples become lists)."""
        return {f.name: jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]):
        """Inverse of `to_dict`; unknown keys are refused with their names."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown field(s) {unknown}; known: {sorted(names)}")
        hints = typing.get_type_hints(cls)
        kw = {}
        for k, v in d.items():
            if isinstance(v, list) and "tuple" in str(hints.get(k, "")).lower():
                v = tuple(v)
            kw[k] = v
        return cls(**kw)


def check_positive_int(cfg, name: str):
    """Refuses cfg.<name> unless a positive int (ValueError naming the field and the value)."""
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"{type(cfg).__name__}.{name} must be a positive int, got {name}={v!r}")


def check_nonneg_float(cfg, name: str):
    """Refuses cfg.<name> unless a number >= 0."""
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not v >= 0:
        raise ValueError(f"{type(cfg).__name__}.{name} must be a float >= 0, got {name}={v!r}")


def check_optional_float(cfg, name: str):
    """Refuses cfg.<name> unless None or a finite number (not a bool)."""
    v = getattr(cfg, name)
    if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not np.isfinite(v)):
        raise ValueError(f"{type(cfg).__name__}.{name} must be None or a finite float, got {name}={v!r}")


def check_rate(cfg, name: str):
    """Refuses cfg.<name> unless in [0, 1)."""
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not 0 <= v < 1:
        raise ValueError(f"{type(cfg).__name__}.{name} must be in [0, 1), got {name}={v!r}")


def check_int_tuple(cfg, name: str, *, min_len: int = 1):
    """Refuses cfg.<name> unless a sequence of >= min_len positive ints; a list becomes a tuple."""
    v = getattr(cfg, name)
    ok = (
        isinstance(v, (tuple, list))
        and len(v) >= min_len
        and all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= 1 for x in v)
    )
    if not ok:
        raise ValueError(
            f"{type(cfg).__name__}.{name} must be a sequence of >= {min_len} positive ints, got {name}={v!r}"
        )
    if isinstance(v, list):
        object.__setattr__(cfg, name, tuple(v))


class Head:
    """Base class: input checks shared by all heads. Subclasses set `config_cls` and implement
    `init`, `loss`, `sample`."""

    config_cls: type = HeadConfig
    name: str = ""

    def __init__(self, config: HeadConfig | None = None):
        config = self.config_cls() if config is None else config
        if not isinstance(config, self.config_cls):
            raise TypeError(
                f"head {self.name!r} needs a {self.config_cls.__name__}, got config of type {type(config).__name__}"
            )
        self.config = config

    # -- checks (static shapes only, so they run under jit) -----------------------------------
    def _check_g(self, g) -> None:
        if getattr(g, "ndim", None) != 3:
            raise ValueError(f"g must be (B, T_o, D_g), got g.shape={getattr(g, 'shape', None)}")

    def _check_actions(self, g, actions, action_is_pad=None) -> None:
        c = self.config
        want = (g.shape[0], c.horizon, c.action_dim)
        if getattr(actions, "shape", None) != want:
            raise ValueError(
                f"actions must be (B, horizon, action_dim)={want}, got actions.shape={getattr(actions, 'shape', None)}"
            )
        if action_is_pad is not None and action_is_pad.shape != want[:2]:
            raise ValueError(
                f"action_is_pad must be (B, horizon)={want[:2]}, got action_is_pad.shape={action_is_pad.shape}"
            )

    def _check_proprio(self, g, proprio, required: bool) -> None:
        if proprio is None:
            if required:
                raise ValueError(f"head {self.name!r} needs proprio (B, T_o, P), got proprio=None")
            return
        if proprio.ndim != 3 or proprio.shape[:2] != g.shape[:2]:
            raise ValueError(
                f"proprio must be (B, T_o, P) with (B, T_o)={g.shape[:2]}, got proprio.shape={proprio.shape}"
            )

    # -- interface ----------------------------------------------------------------------------
    def init(self, rng: Array, g: Array, actions: Array, *, proprio: Array | None = None) -> Variables:
        raise NotImplementedError

    def loss(
        self,
        variables: Variables,
        g: Array,
        actions: Array,
        rng: Array,
        train: bool = True,
        *,
        proprio: Array | None = None,
        action_is_pad: Array | None = None,
    ) -> tuple[Array, dict[str, Array]]:
        raise NotImplementedError

    def sample(
        self,
        variables: Variables,
        g: Array,
        rng: Array,
        *,
        proprio: Array | None = None,
        noise: Mapping[str, Array] | None = None,
    ) -> Array:
        raise NotImplementedError

    def sampler_noise(self, rng: Array, batch: int) -> dict[str, Array]:
        """The random numbers `sample` draws from rng, as arrays to pass in as `sample(noise=...)`
        (e.g. as inputs of an ONNX graph, which has no keyed random numbers). Deterministic
        heads draw none: {}."""
        return {}


def masked_mean(err: Array, action_is_pad: Array | None) -> Array:
    """Mean of err (B, horizon, A) with padded steps zeroed, divided by the full element count
    (as LeRobot's ACT does: padded steps count as zero error)."""
    if action_is_pad is not None:
        err = err * (~action_is_pad)[..., None].astype(err.dtype)
    return jnp.mean(err)
