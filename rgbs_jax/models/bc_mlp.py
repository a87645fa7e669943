"""Behaviour-cloning MLP head ("bc_mlp"), paper App. E.

The paper projects "each vector modality" to 256 and concatenates the per-modality features over
the observation history. Here the modalities have already been fused into one token g_t per step
(the fusion owns the per-modality encoders), so the head projects each g_t to `feature_dim` (256),
concatenates over T_o, and regresses the actions with an MLP [512, 256] (ReLU, dropout 0.1) under
an MSE loss. Default: T_o 1, horizon 1 (the next action only).

With a chunk (horizon > 1) the policy can be evaluated with the original ACT's temporal ensembling
(`temporal_ensemble_coeff` = m, as `ACTConfig`'s: a window predicted every control step, the
overlapping predictions averaged with weights exp(-m i), i = 0 the oldest;
`rgbs_jax.policy.temporal_ensemble_step`); training is unchanged.

    g (B, T_o, D_g) -> Linear(256) per step -> flatten (B, T_o * 256)
      -> [Linear(512) ReLU Dropout] -> [Linear(256) ReLU Dropout] -> Linear(horizon * A)
      -> (B, horizon, A)
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax

from envs.robot import constants as rc
from rgbs_jax.models import head_base as base

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class BCMLPConfig(base.HeadConfig):
    """BC-MLP head. Defaults: the paper's (App. E, Table 6)."""

    action_dim: int = rc.NUM_JOINTS
    horizon: int = 1
    feature_dim: int = 256
    hidden_dims: tuple[int, ...] = (512, 256)
    dropout: float = 0.1
    temporal_ensemble_coeff: float | None = None  # None: execute n_action_steps per chunk

    def __post_init__(self):
        super().__post_init__()
        base.check_positive_int(self, "feature_dim")
        base.check_int_tuple(self, "hidden_dims")
        base.check_rate(self, "dropout")
        base.check_optional_float(self, "temporal_ensemble_coeff")


class BCMLPModule(nn.Module):
    config: BCMLPConfig

    @nn.compact
    def __call__(self, g: Array, *, train: bool) -> Array:
        c = self.config
        B = g.shape[0]
        x = nn.Dense(c.feature_dim, name="g_proj")(g).reshape(B, -1)  # (B, T_o * feature_dim)
        for i, h in enumerate(c.hidden_dims):
            x = nn.relu(nn.Dense(h, name=f"hidden_{i}")(x))
            x = nn.Dropout(c.dropout, deterministic=not train)(x)
        x = nn.Dense(c.horizon * c.action_dim, name="out")(x)
        return x.reshape(B, c.horizon, c.action_dim)


class BCMLPHead(base.Head):
    """MSE regression of the next `horizon` actions. Variables: {"params": ...}."""

    config_cls = BCMLPConfig
    name = "bc_mlp"

    def __init__(self, config: BCMLPConfig | None = None):
        super().__init__(config)
        self.module = BCMLPModule(self.config)

    def init(self, rng, g, actions=None, *, proprio=None):
        self._check_g(g)
        return jax.jit(lambda r, g: self.module.init({"params": r}, g, train=False))(rng, g)

    def loss(self, variables, g, actions, rng, train=True, *, proprio=None, action_is_pad=None):
        """MSE. g (B, T_o, D_g), actions (B, horizon, A) -> (loss, {"loss", "mse"})."""
        self._check_g(g)
        self._check_actions(g, actions, action_is_pad)
        pred = self.module.apply(variables, g, train=train, rngs={"dropout": rng})
        loss = base.masked_mean((pred - actions) ** 2, action_is_pad)
        return loss, {"loss": loss, "mse": loss}

    def sample(self, variables, g, rng, *, proprio=None, noise=None):
        """g (B, T_o, D_g) -> (B, horizon, A); deterministic, rng unused."""
        self._check_g(g)
        return self.module.apply(variables, g, train=False)
