"""Action Chunking Transformer head ("act"): CVAE transformer encoder-decoder (Zhao et al. 2023).

Follows LeRobot's `ACT` (lerobot/policies/act/modeling_act.py), with the image feature-map tokens
replaced by the fused condition tokens g (one per observation step):

  CVAE encoder (training only), tokens [CLS, proprio_{t}, a_1 .. a_chunk] + fixed sinusoidal
    positions -> 4 post-norm transformer layers -> CLS -> Linear -> (mu, log sigma^2), 32-d latent;
    z = mu + sigma * N(0, I) with train=True; z = 0 (the prior mean) otherwise, and then the KL
    term is 0 (LeRobot's eval behaviour).
  Encoder, tokens [Linear(z), Linear(proprio_t), Linear(g_1) .. Linear(g_{T_o})] + learned
    positions (initialized N(0, 1) as torch's nn.Embedding in both references) -> 4 post-norm layers (hidden 512, 8 heads, feedforward 3200, ReLU, dropout 0.1).
  Decoder: `chunk` learned query positions (N(0, 1)) on zero inputs (`decoder_input`), self-attention, cross-attention
    to the encoder output, feedforward; 1 post-norm layer, final LayerNorm -> Linear -> (B, chunk, A).
  Loss: L1 (padded steps zeroed) + kl_weight * KL(q(z | a, s) || N(0, I)), KL summed over latent
    dims and averaged over the batch.

proprio_t is the last observation step's proprioception (ACT observes one step; with T_o > 1 the
g tokens carry the history).

Temporal ensembling (the original ACT's evaluation, Zhao et al. 2023, Alg. 2), when
`temporal_ensemble_coeff` = m is set: at evaluation a window is predicted at every control step and
the action executed at step t is the average of all predictions made for t so far, the i-th oldest
weighted exp(-m i) (the original's m = 0.01; `rgbs_jax.policy.temporal_ensemble_step`).
`n_action_steps` then only sets the training windows (their end padding); training is unchanged.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from rgbs_jax.models import head_base as base

Array = jax.Array


def sinusoidal_positions(n: int, dim: int) -> np.ndarray:
    """The transformer's fixed 1-D sinusoidal table (n, dim), as LeRobot's
    `create_sinusoidal_pos_embedding`: even columns sin(p / 10000^(2i/d)), odd columns cos."""
    p = np.arange(n, dtype=np.float64)[:, None]
    i = np.arange(dim, dtype=np.float64)[None, :]
    angle = p / np.power(10000.0, 2 * (i // 2) / dim)
    table = np.where(i % 2 == 0, np.sin(angle), np.cos(angle))
    return table.astype(np.float32)


# The decoder's input: "zeros" (DETR's, kept by the original ACT and LeRobot: the query positions
# enter only the attention's queries and keys) or "query_pos" (the query positions are also the
# decoder's input, so each chunk position has its own residual stream). With zeros, everything
# that tells chunk position j from k after the decoder is the cross-attention's mix of the memory's
# value vectors; LeRobot's memory has hundreds of image feature-map tokens, ours 2 + T_o tokens
# (z, proprio, one g per step), so per head a position's output is a convex mix of 3 vectors.
DECODER_INPUTS = ("zeros", "query_pos")


@dataclasses.dataclass(frozen=True)
class ACTConfig(base.HeadConfig):
    """ACT head. Defaults: the paper's ACT (App. E, Table 6): chunk 16 (execute 8)."""

    action_dim: int = rc.NUM_JOINTS
    horizon: int = 16  # chunk size
    dim_model: int = 512
    n_heads: int = 8
    dim_feedforward: int = 3200
    n_encoder_layers: int = 4
    n_decoder_layers: int = 1
    n_vae_encoder_layers: int = 4
    latent_dim: int = 32
    dropout: float = 0.1
    kl_weight: float = 10.0
    use_vae: bool = True
    temporal_ensemble_coeff: float | None = None  # None: execute n_action_steps per chunk
    position_init_std: float = 1.0  # learned positions ~ N(0, s^2): torch nn.Embedding's N(0, 1)
    decoder_input: str = "zeros"  # DECODER_INPUTS: the decoder's input stream

    def __post_init__(self):
        super().__post_init__()
        for f in (
            "dim_model",
            "n_heads",
            "dim_feedforward",
            "n_encoder_layers",
            "n_decoder_layers",
            "n_vae_encoder_layers",
            "latent_dim",
        ):
            base.check_positive_int(self, f)
        if self.dim_model % self.n_heads:
            raise ValueError(
                f"ACTConfig.dim_model must be divisible by n_heads. Got "
                f"dim_model={self.dim_model} and n_heads={self.n_heads}"
            )
        base.check_rate(self, "dropout")
        base.check_nonneg_float(self, "kl_weight")
        base.check_nonneg_float(self, "position_init_std")
        base.check_optional_float(self, "temporal_ensemble_coeff")
        if self.decoder_input not in DECODER_INPUTS:
            raise ValueError(
                f"ACTConfig.decoder_input must be one of {list(DECODER_INPUTS)}, got "
                f"decoder_input={self.decoder_input!r}"
            )


class _FFN(nn.Module):
    dim_model: int
    dim_feedforward: int
    dropout: float

    @nn.compact
    def __call__(self, x, train):
        h = nn.relu(nn.Dense(self.dim_feedforward, name="linear1")(x))
        h = nn.Dropout(self.dropout, deterministic=not train)(h)
        return nn.Dense(self.dim_model, name="linear2")(h)


class _EncoderLayer(nn.Module):
    """Post-norm layer: x = LN(x + SA(x + pos, x + pos, x)); x = LN(x + FFN(x))."""

    dim_model: int
    n_heads: int
    dim_feedforward: int
    dropout: float

    @nn.compact
    def __call__(self, x, pos, train, mask=None):
        drop = lambda h: nn.Dropout(self.dropout, deterministic=not train)(h)  # noqa: E731
        q = x + pos
        h = nn.MultiHeadDotProductAttention(
            num_heads=self.n_heads, dropout_rate=self.dropout, deterministic=not train, name="self_attn"
        )(q, q, x, mask=mask)
        x = nn.LayerNorm(name="norm1")(x + drop(h))
        h = _FFN(self.dim_model, self.dim_feedforward, self.dropout, name="ffn")(x, train)
        return nn.LayerNorm(name="norm2")(x + drop(h))


class _DecoderLayer(nn.Module):
    dim_model: int
    n_heads: int
    dim_feedforward: int
    dropout: float

    @nn.compact
    def __call__(self, x, memory, query_pos, memory_pos, train):
        drop = lambda h: nn.Dropout(self.dropout, deterministic=not train)(h)  # noqa: E731
        attn = lambda name: nn.MultiHeadDotProductAttention(  # noqa: E731
            num_heads=self.n_heads, dropout_rate=self.dropout, deterministic=not train, name=name
        )
        q = x + query_pos
        x = nn.LayerNorm(name="norm1")(x + drop(attn("self_attn")(q, q, x)))
        h = attn("cross_attn")(x + query_pos, memory + memory_pos, memory)
        x = nn.LayerNorm(name="norm2")(x + drop(h))
        h = _FFN(self.dim_model, self.dim_feedforward, self.dropout, name="ffn")(x, train)
        return nn.LayerNorm(name="norm3")(x + drop(h))


class ACTModule(nn.Module):
    """g (B, T_o, D_g), proprio (B, P) [, actions (B, chunk, A)] -> (actions_hat, (mu, logvar))."""

    config: ACTConfig

    @nn.compact
    def __call__(self, g, proprio, actions=None, action_is_pad=None, *, train: bool):
        c = self.config
        B, T_o, _ = g.shape
        D = c.dim_model
        layer_kw = dict(dim_model=D, n_heads=c.n_heads, dim_feedforward=c.dim_feedforward, dropout=c.dropout)

        mu = logvar = None
        # As LeRobot: the CVAE encoder runs only in training; otherwise z is the prior mean.
        if c.use_vae and actions is not None and train:
            cls = self.param("vae_cls", nn.initializers.normal(0.02), (1, 1, D))
            tokens = jnp.concatenate(
                [
                    jnp.broadcast_to(cls, (B, 1, D)),
                    nn.Dense(D, name="vae_proprio_proj")(proprio)[:, None],
                    nn.Dense(D, name="vae_action_proj")(actions),
                ],
                axis=1,
            )  # (B, 2 + chunk, D)
            pos = jnp.asarray(sinusoidal_positions(2 + c.horizon, D))[None]
            mask = None
            if action_is_pad is not None:
                keep = jnp.concatenate([jnp.ones((B, 2), bool), ~action_is_pad], axis=1)
                mask = keep[:, None, None, :]  # (B, 1, 1, keys)
            h = tokens
            for i in range(c.n_vae_encoder_layers):
                h = _EncoderLayer(**layer_kw, name=f"vae_encoder_{i}")(h, pos, train, mask)
            stats = nn.Dense(2 * c.latent_dim, name="vae_latent_proj")(h[:, 0])
            mu, logvar = stats[:, : c.latent_dim], stats[:, c.latent_dim :]
            z = mu + jnp.exp(0.5 * logvar) * jax.random.normal(self.make_rng("latent"), mu.shape, mu.dtype)
        else:
            z = jnp.zeros((B, c.latent_dim), g.dtype)  # prior mean

        tokens = jnp.concatenate(
            [
                nn.Dense(D, name="latent_proj")(z)[:, None],
                nn.Dense(D, name="proprio_proj")(proprio)[:, None],
                nn.Dense(D, name="g_proj")(g),
            ],
            axis=1,
        )  # (B, 2 + T_o, D)
        enc_pos = self.param("encoder_pos", nn.initializers.normal(c.position_init_std), (1, 2 + T_o, D))
        h = tokens
        for i in range(c.n_encoder_layers):
            h = _EncoderLayer(**layer_kw, name=f"encoder_{i}")(h, enc_pos, train)

        query_pos = self.param("query_pos", nn.initializers.normal(c.position_init_std), (1, c.horizon, D))
        if c.decoder_input == "zeros":
            x = jnp.zeros((B, c.horizon, D), g.dtype)
        else:
            x = jnp.broadcast_to(query_pos.astype(g.dtype), (B, c.horizon, D))
        for i in range(c.n_decoder_layers):
            x = _DecoderLayer(**layer_kw, name=f"decoder_{i}")(x, h, query_pos, enc_pos, train)
        x = nn.LayerNorm(name="decoder_norm")(x)
        return nn.Dense(c.action_dim, name="action_head")(x), (mu, logvar)


class ACTHead(base.Head):
    """ACT with a CVAE. Variables: {"params": ...}. Needs proprio (B, T_o, P).

    rng streams: "dropout" and "latent" (the CVAE sample), both split from `rng` in `loss`.
    """

    config_cls = ACTConfig
    name = "act"

    def __init__(self, config: ACTConfig | None = None):
        super().__init__(config)
        self.module = ACTModule(self.config)

    def init(self, rng, g, actions=None, *, proprio=None):
        self._check_g(g)
        self._check_proprio(g, proprio, required=True)
        c = self.config
        if actions is None:
            actions = jnp.zeros((g.shape[0], c.horizon, c.action_dim), jnp.float32)
        self._check_actions(g, actions)
        k1, k2, k3 = jax.random.split(rng, 3)
        # train=True so that the CVAE encoder's parameters are created too.
        return jax.jit(
            lambda k1, k2, k3, g, s, a: self.module.init(
                {"params": k1, "dropout": k2, "latent": k3}, g, s, a, train=True
            )
        )(k1, k2, k3, g, proprio[:, -1], actions)

    def loss(self, variables, g, actions, rng, train=True, *, proprio=None, action_is_pad=None):
        """L1 + kl_weight * KL. g (B, T_o, D_g), actions (B, chunk, A), proprio (B, T_o, P)
        -> (loss, {"loss", "l1", "kl"})."""
        self._check_g(g)
        self._check_actions(g, actions, action_is_pad)
        self._check_proprio(g, proprio, required=True)
        k_drop, k_lat = jax.random.split(rng)
        pred, (mu, logvar) = self.module.apply(
            variables, g, proprio[:, -1], actions, action_is_pad, train=train, rngs={"dropout": k_drop, "latent": k_lat}
        )
        l1 = base.masked_mean(jnp.abs(pred - actions), action_is_pad)
        if mu is None:
            kl = jnp.zeros((), l1.dtype)
        else:
            kl = jnp.mean(jnp.sum(-0.5 * (1 + logvar - mu**2 - jnp.exp(logvar)), axis=-1))
        loss = l1 + self.config.kl_weight * kl
        return loss, {"loss": loss, "l1": l1, "kl": kl}

    def sample(self, variables, g, rng, *, proprio=None, noise=None):
        """Deterministic chunk with z = 0: g (B, T_o, D_g), proprio (B, T_o, P) -> (B, chunk, A).
        rng is unused (kept for the common head interface)."""
        self._check_g(g)
        self._check_proprio(g, proprio, required=True)
        pred, _ = self.module.apply(variables, g, proprio[:, -1], train=False)
        return pred
