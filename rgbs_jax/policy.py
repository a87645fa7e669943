"""Policy = fusion (observations -> condition tokens g) + head (g -> action chunk).

    obs = {"rgb": (B, T_o, C, H, W, 3) [0, 1], "saliency": (B, T_o, C, H, W) [0, 1],
           "proprio": (B, T_o, 22) normalized, "tactile": (B, T_o, 44) normalized}
    fusion(obs, train) -> g (B, T_o, D_g)            # rgbs_jax.models.fusion
    head.loss(g, action) / head.sample(g) -> (B, horizon, 22)   # rgbs_jax.models.heads

Time convention (diffusion_policy's): at control step t the observations are steps
t - T_o + 1 .. t and the action window of `horizon` steps starts at the FIRST observation step,
i.e. batch["action"][:, j] is the action at time t - T_o + 1 + j. `predict_action_chunk` returns
the actions to execute from now on, indices [T_o - 1, T_o - 1 + n_action_steps) of the predicted
window, so it requires horizon >= T_o - 1 + n_action_steps. With T_o = 1 (the ACT and BC-MLP rows)
the window simply starts at the current step. Actions are normalized (the DP head clips its x0
estimate to [-1, 1], so the data pipeline should min-max normalize actions to [-1, 1]).

Variables are one pytree {"fusion": fusion variables, "head": head variables}; only the "params"
collections are trained (`params_of`, `with_params`, `trainable_mask`). The `Policy` object itself
is static (it holds the config and the Flax modules) and its methods are pure, jit-able functions of
(variables, inputs, rng).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from rgbs_jax.models import head_base, heads
from rgbs_jax.models.resnet import count_params  # noqa: F401  (one copy; part of this module's API)

Array = jax.Array

# Table 6 (App. E): (obs steps, prediction horizon, executed steps) per head.
PAPER_HORIZONS = {"dp": (5, 24, 16), "act": (1, 16, 8), "bc_mlp": (1, 1, 1)}


def _fusion_module():
    # Imported lazily: the fusion module (and its ResNet) is only needed when a real fusion is used.
    from rgbs_jax.models import fusion

    return fusion


def _default_fusion():
    return _fusion_module().FusionConfig()


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Everything needed to rebuild a policy; saved as JSON next to checkpoints.

    Attributes:
      fusion: a `rgbs_jax.models.fusion.FusionConfig` (default: the paper's "rgbs"), or None when
        the fusion module is passed to `Policy` directly (tests, custom encoders).
      head: registered head name, "dp" | "act" | "bc_mlp".
      head_config: that head's config; None builds its defaults with horizon=action_horizon.
      obs_horizon: T_o, observation steps per prediction.
      action_horizon: predicted window length (= head_config.horizon).
      n_action_steps: actions executed per prediction, taken from index obs_horizon - 1.
    """

    fusion: Any = dataclasses.field(default_factory=_default_fusion)
    head: str = "dp"
    head_config: heads.HeadConfig | None = None
    obs_horizon: int = 5
    action_horizon: int = 24
    n_action_steps: int = 16

    def __post_init__(self):
        if self.head not in heads.head_names():
            raise ValueError(f"PolicyConfig.head must be one of {list(heads.head_names())}, got head={self.head!r}")
        for f in ("obs_horizon", "action_horizon", "n_action_steps"):
            head_base.check_positive_int(self, f)
        cls = heads.head_class(self.head).config_cls
        if self.head_config is None:
            object.__setattr__(self, "head_config", cls(horizon=self.action_horizon))
        elif not isinstance(self.head_config, cls):
            raise TypeError(
                f"PolicyConfig.head_config for head={self.head!r} must be a "
                f"{cls.__name__}, got {type(self.head_config).__name__}"
            )
        if self.head_config.horizon != self.action_horizon:
            raise ValueError(
                f"PolicyConfig.action_horizon must equal head_config.horizon. Got "
                f"action_horizon={self.action_horizon} and head_config.horizon="
                f"{self.head_config.horizon}"
            )
        need = self.obs_horizon - 1 + self.n_action_steps
        if self.action_horizon < need:
            raise ValueError(
                f"PolicyConfig.action_horizon must be >= obs_horizon - 1 + "
                f"n_action_steps = {need} (executed actions start at index "
                f"obs_horizon - 1). Got action_horizon={self.action_horizon}, "
                f"obs_horizon={self.obs_horizon}, n_action_steps="
                f"{self.n_action_steps}"
            )
        if self.fusion is not None and not dataclasses.is_dataclass(self.fusion):
            raise TypeError(f"PolicyConfig.fusion must be a FusionConfig or None, got {type(self.fusion).__name__}")

    @property
    def action_dim(self) -> int:
        return self.head_config.action_dim

    @property
    def action_start(self) -> int:
        """Index in the predicted window of the first action to execute (obs_horizon - 1)."""
        return self.obs_horizon - 1

    def replace(self, **kw) -> PolicyConfig:
        return dataclasses.replace(self, **kw)

    def with_sampler(
        self, sampler: str | None = None, num_inference_steps: int | None = None, *, strict: bool = False
    ) -> PolicyConfig:
        """This config with the DP head's sampler / inference steps replaced (None: unchanged).
        Other heads have no sampler: they are returned as they are, or, with `strict` (the
        exporter: a sampler asked for explicitly), refused with a ValueError."""
        if sampler is None and num_inference_steps is None:
            return self
        if self.head != "dp":
            if strict:
                raise ValueError(
                    f"sampler={sampler!r} / num_inference_steps={num_inference_steps!r} "
                    f"apply to the diffusion head only; head={self.head!r}"
                )
            return self
        hc = self.head_config
        hc = dataclasses.replace(
            hc, sampler=sampler or hc.sampler, num_inference_steps=num_inference_steps or hc.num_inference_steps
        )
        return self.replace(head_config=hc)

    @property
    def dtype(self) -> str:
        """The networks' computation dtype: "bfloat16" when the fusion's trunks or the head
        compute in it (`rgbs_jax.models.precision`), else "float32"."""
        names = {getattr(self.fusion, "dtype", "float32"), getattr(self.head_config, "dtype", "float32")}
        return "bfloat16" if "bfloat16" in names else "float32"

    def with_dtype(self, dtype: str) -> PolicyConfig:
        """This config with the computation dtype of the fusion's trunks and of the head (where
        its config has one: the diffusion head) set to `dtype` ("float32" | "bfloat16")."""
        from rgbs_jax.models import precision

        precision.check_dtype("PolicyConfig", dtype)
        kw = {}
        if self.fusion is not None:
            kw["fusion"] = dataclasses.replace(self.fusion, dtype=dtype)
        if any(f.name == "dtype" for f in dataclasses.fields(self.head_config)):
            kw["head_config"] = dataclasses.replace(self.head_config, dtype=dtype)
        return self.replace(**kw)

    def with_inference_weights(self, inference_weights: str) -> PolicyConfig:
        """This config with the diffusion U-Net's inference weights stored as `inference_weights`
        ("dtype" | "int8", `DiffusionConfig.inference_weights`); refused for other heads."""
        if self.head != "dp":
            raise ValueError(
                f"inference_weights={inference_weights!r} applies to the diffusion head only; head={self.head!r}"
            )
        return self.replace(head_config=dataclasses.replace(self.head_config, inference_weights=inference_weights))

    # -- serialization ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        fusion = None
        if self.fusion is not None:
            fusion = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self.fusion).items()}
        return {
            "fusion": fusion,
            "head": self.head,
            "head_config": self.head_config.to_dict(),
            "obs_horizon": self.obs_horizon,
            "action_horizon": self.action_horizon,
            "n_action_steps": self.n_action_steps,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PolicyConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"PolicyConfig: unknown field(s) {unknown}; known: {sorted(known)}")
        d = dict(d)
        head = d.get("head", "dp")
        if d.get("head_config") is not None:
            d["head_config"] = heads.head_config_from_dict(head, d["head_config"])
        if d.get("fusion") is not None:
            d["fusion"] = _fusion_module().FusionConfig(**d["fusion"])
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, s: str) -> PolicyConfig:
        return cls.from_dict(json.loads(s))


def with_encoder_norm(fusion_overrides: Mapping[str, Any]) -> dict:
    """FusionConfig overrides with the ResNet normalization chosen when they do not name one:
    frozen BatchNorm for ImageNet weights (`pretrained` set), GroupNorm for training from scratch
    (diffusion_policy's `replace_bn_with_gn`: frozen BatchNorm at its initial statistics is no
    normalization at all)."""
    out = dict(fusion_overrides)
    if "norm" not in out:
        out["norm"] = "batch" if out.get("pretrained") else "group"
    return out


def paper_config(head: str = "dp", fusion: str = "rgbs", **fusion_overrides) -> PolicyConfig:
    """The paper's configuration of `head` (Table 6 horizons, App. E sizes) with fusion `fusion`.

    The ResNet-18 uses GroupNorm unless `pretrained` names ImageNet weights (`with_encoder_norm`).
    """
    if head not in PAPER_HORIZONS:
        raise ValueError(f"head={head!r}; paper configs exist for {sorted(PAPER_HORIZONS)}")
    t_o, horizon, n_exec = PAPER_HORIZONS[head]
    fcfg = _fusion_module().FusionConfig(name=fusion, **with_encoder_norm(fusion_overrides))
    return PolicyConfig(
        fusion=fcfg,
        head=head,
        head_config=heads.head_config(head, horizon=horizon),
        obs_horizon=t_o,
        action_horizon=horizon,
        n_action_steps=n_exec,
    )


# Small sizes for tests and CPU runs ("used for testing only").
_TINY_HEADS = {
    "dp": dict(down_dims=(32, 64, 128), step_embed_dim=32, kernel_size=5, n_groups=8),
    "act": dict(
        dim_model=32,
        n_heads=4,
        dim_feedforward=64,
        n_encoder_layers=2,
        n_decoder_layers=1,
        n_vae_encoder_layers=2,
        latent_dim=8,
    ),
    "bc_mlp": dict(feature_dim=32, hidden_dims=(64, 32)),
}
_TINY_HORIZONS = {"dp": (2, 8, 4), "act": (1, 8, 4), "bc_mlp": (1, 1, 1)}


def tiny_config(head: str = "dp", fusion: str | None = "rgbs", **head_overrides) -> PolicyConfig:
    """A CPU-sized preset: tiny head (DP: down_dims (32, 64, 128), horizon 8, T_o 2, execute 4) and,
    unless fusion is None, a 64x64-pixel, width-16 GroupNorm ResNet fusion of kind `fusion`."""
    if head not in _TINY_HEADS:
        raise ValueError(f"head={head!r}; tiny configs exist for {sorted(_TINY_HEADS)}")
    t_o, horizon, n_exec = _TINY_HORIZONS[head]
    kw = dict(_TINY_HEADS[head], horizon=horizon)
    kw.update(head_overrides)
    fcfg = None
    if fusion is not None:
        fcfg = _fusion_module().FusionConfig(
            name=fusion,
            image_size=(64, 64),
            resnet_width=16,
            norm="group",
            feature_dim=16,
            num_keypoints=8,
            attn_dim=32,
            attn_out_dim=32,
            clip_embed_dim=32,
            clip_proj_dim=16,
            clip_tactile_hidden=32,
        )
    return PolicyConfig(
        fusion=fcfg,
        head=head,
        head_config=heads.head_config(head, **kw),
        obs_horizon=t_o,
        action_horizon=kw["horizon"],
        n_action_steps=n_exec,
    )


class Policy:
    """Fusion + head with pure methods on a variables pytree {"fusion": ..., "head": ...}.

    Args:
      config: the PolicyConfig.
      fusion_module: a Flax module `(obs, train=bool) -> g (B, T_o, D_g)` to use instead of
        `make_fusion(config.fusion)` (config.fusion may then be None).
    """

    def __init__(self, config: PolicyConfig, fusion_module: nn.Module | None = None):
        if not isinstance(config, PolicyConfig):
            raise TypeError(f"Policy needs a PolicyConfig, got {type(config).__name__}")
        self.config = config
        self._real_fusion = fusion_module is None
        if fusion_module is None:
            if config.fusion is None:
                raise ValueError("PolicyConfig.fusion is None: pass fusion_module to Policy")
            fusion_module = _fusion_module().make_fusion(config.fusion)
        self.fusion = fusion_module
        self.head = heads.make_head(config.head, config.head_config)

    # -- checks -------------------------------------------------------------------------------
    def _check_obs(self, obs: Mapping[str, Array]) -> tuple[int, int]:
        if not isinstance(obs, Mapping) or "proprio" not in obs:
            keys = sorted(obs) if isinstance(obs, Mapping) else type(obs).__name__
            raise ValueError(f"obs must be a dict with at least 'proprio', got {keys}")
        shape = tuple(obs["proprio"].shape)
        if len(shape) != 3 or shape[1] != self.config.obs_horizon:
            raise ValueError(f"obs['proprio'] must be (B, obs_horizon={self.config.obs_horizon}, P), got shape {shape}")
        return shape[0], shape[1]

    def _check_batch(self, batch: Mapping[str, Any]) -> None:
        for k in ("obs", "action"):
            if k not in batch:
                raise ValueError(f"batch needs key {k!r}, got keys {sorted(batch)}")
        B, _ = self._check_obs(batch["obs"])
        c = self.config
        want = (B, c.action_horizon, c.action_dim)
        if tuple(batch["action"].shape) != want:
            raise ValueError(
                f"batch['action'] must be (B, action_horizon, action_dim)={want}, "
                f"got shape {tuple(batch['action'].shape)}"
            )

    # -- pure functions -----------------------------------------------------------------------
    def init(self, rng: Array, example_obs: Mapping[str, Array]) -> dict:
        """Variables {"fusion": ..., "head": ...} for observations shaped like example_obs.

        Uses `init_fusion` (which loads pretrained ResNet-18 weights when config.fusion names
        them) for a registry fusion.
        """
        self._check_obs(example_obs)
        k_f, k_d, k_h = jax.random.split(rng, 3)
        if self._real_fusion:
            fv = _fusion_module().init_fusion(self.config.fusion, k_f, example_obs)
        else:
            fv = self.fusion.init({"params": k_f, "dropout": k_d}, example_obs, train=False)
        g = jax.eval_shape(lambda v, o: self.fusion.apply(v, o, train=False), fv, example_obs)
        g = jnp.zeros(g.shape, g.dtype)
        c = self.config
        actions = jnp.zeros((g.shape[0], c.action_horizon, c.action_dim), jnp.float32)
        hv = _jitted_head_init(c.head, c.head_config)(k_h, g, actions, jnp.asarray(example_obs["proprio"]))
        return {"fusion": dict(fv), "head": dict(hv)}

    def encode(self, variables, obs, rng: Array | None = None, *, train: bool = False) -> Array:
        """obs -> g (B, T_o, D_g). rng feeds the fusion's dropout when train=True."""
        rngs = {"dropout": rng} if rng is not None else {}
        return self.fusion.apply(variables["fusion"], obs, train=train, rngs=rngs)

    def compute_loss(
        self, variables, batch: Mapping[str, Any], rng: Array, *, train: bool = True
    ) -> tuple[Array, dict[str, Array]]:
        """Training loss on a batch.

        Args:
          batch: {"obs": obs dict (B, T_o, ...), "action": (B, action_horizon, action_dim)
            normalized, optional "action_is_pad": (B, action_horizon) bool}.
          rng: randomness for dropout, diffusion noise/timesteps, the ACT latent.
        Returns:
          (scalar loss, metrics dict of scalars, the head's terms).
        """
        self._check_batch(batch)
        k_f, k_h = jax.random.split(rng)
        obs = batch["obs"]
        g = self.encode(variables, obs, k_f, train=train)
        return self.head.loss(
            variables["head"],
            g,
            batch["action"],
            k_h,
            train,
            proprio=obs["proprio"],
            action_is_pad=batch.get("action_is_pad"),
        )

    @property
    def per_step_conditioning(self) -> bool:
        """Whether the condition token of step t depends on step t's observation only (every
        registry fusion but ``clip``, whose tactile encoder reads a window of past steps). Then
        ``encode`` of a one-step observation gives that step's token, and a runtime can encode
        each observation once, when it arrives (`rgbs_jax.runtime`'s streaming mode)."""
        return bool(getattr(self.fusion, "per_step", False))

    def sample_from_condition(
        self, variables, g: Array, proprio: Array, rng: Array, noise: Mapping[str, Array] | None = None
    ) -> Array:
        """The whole predicted window (B, action_horizon, action_dim), normalized, from the
        condition tokens g (B, T_o, D_g) of `encode` and the normalized proprio (B, T_o, P).
        `predict_full_chunk` is `encode` followed by this, with the same use of `rng`. noise:
        the sampler's random numbers given instead of drawn from rng (`sampler_noise(rng, B)`
        gives the same actions; rng is then unused)."""
        c = self.config
        if g.ndim != 3 or g.shape[1] != c.obs_horizon:
            raise ValueError(f"g must be (B, obs_horizon={c.obs_horizon}, D_g), got shape {tuple(g.shape)}")
        if tuple(proprio.shape[:2]) != tuple(g.shape[:2]):
            raise ValueError(
                f"proprio must be (B, T_o, P) = {tuple(g.shape[:2])} + (P,), got shape {tuple(proprio.shape)}"
            )
        if noise is not None:
            return self.head.sample(variables["head"], g, None, proprio=proprio, noise=noise)
        _, k_h = jax.random.split(rng)
        return self.head.sample(variables["head"], g, k_h, proprio=proprio)

    def sampler_noise(self, rng: Array, batch: int) -> dict[str, Array]:
        """The head's random numbers that `sample_from_condition(..., rng)` draws, as arrays
        (`Head.sampler_noise`; {} for a deterministic head): passed as `noise=`, the same actions."""
        _, k_h = jax.random.split(rng)
        return self.head.sampler_noise(k_h, batch)

    def predict_full_chunk(
        self, variables, obs: Mapping[str, Array], rng: Array, noise: Mapping[str, Array] | None = None
    ) -> Array:
        """The whole predicted window (B, action_horizon, action_dim), normalized."""
        self._check_obs(obs)
        g = self.encode(variables, obs, train=False)
        return self.sample_from_condition(variables, g, obs["proprio"], rng, noise)

    def predict_action_chunk(
        self, variables, obs: Mapping[str, Array], rng: Array, noise: Mapping[str, Array] | None = None
    ) -> Array:
        """Actions to execute now: (B, n_action_steps, action_dim), normalized.

        Indices [obs_horizon - 1, obs_horizon - 1 + n_action_steps) of the predicted window. The
        sampler (DDPM/DDIM and its number of steps) is the head config's, static under jit.
        noise: the sampler's random numbers given (`sampler_noise`), rng then unused.
        """
        full = self.predict_full_chunk(variables, obs, rng, noise)
        s = self.config.action_start
        return full[:, s : s + self.config.n_action_steps]

    @property
    def temporal_ensemble_coeff(self) -> float | None:
        """m of the head's temporal ensembling (ACT's `temporal_ensemble_coeff`), or None: then a
        chunk of `n_action_steps` is executed per prediction; with m, a window is predicted at
        every step and the overlapping predictions are averaged (`temporal_ensemble_step`)."""
        m = getattr(self.config.head_config, "temporal_ensemble_coeff", None)
        return None if m is None else float(m)

    def predict_ensemble_window(self, variables, obs: Mapping[str, Array], rng: Array) -> Array:
        """The actions predicted from now to the window's end, (B, action_horizon - obs_horizon + 1,
        action_dim), normalized: what temporal ensembling averages (`temporal_ensemble_step`)."""
        return self.predict_full_chunk(variables, obs, rng)[:, self.config.action_start :]

    def inference_variables(self, variables) -> dict:
        """`variables` as inference reads them: with a bfloat16 head (the diffusion U-Net, whose
        weights every denoising step reads), its convolution and dense weights stored in bfloat16
        once (`precision.cast_layer_weights`: half the bytes per step, exactly the actions of the
        float32 weights under the same config); with `DiffusionConfig.inference_weights = "int8"`,
        its kernels in int8 with per-output-channel scales (`precision.quantize_layer_weights`:
        a quarter of float32's bytes, actions within the quantization error); else unchanged. The
        fusion, run once per chunk, keeps its float32 weights. Not for training: the optimizer
        keeps float32 master weights."""
        hc = self.config.head_config
        dt = getattr(hc, "dtype", "float32")
        int8 = getattr(hc, "inference_weights", "dtype") == "int8"
        if dt == "float32" and not int8:
            return variables
        from rgbs_jax.models import precision

        params = self.params_of(variables)
        head = (precision.quantize_layer_weights if int8 else precision.cast_layer_weights)(params["head"], dt)
        return self.with_params(variables, {"fusion": params["fusion"], "head": head})

    # -- parameters ---------------------------------------------------------------------------
    @staticmethod
    def params_of(variables) -> dict:
        """The trainable collections: {"fusion": fusion params, "head": head params}."""
        return {"fusion": variables["fusion"]["params"], "head": variables["head"]["params"]}

    @staticmethod
    def with_params(variables, params) -> dict:
        """variables with its "params" collections replaced by `params` (from `params_of`)."""
        return {
            "fusion": {**variables["fusion"], "params": params["fusion"]},
            "head": {**variables["head"], "params": params["head"]},
        }

    def trainable_mask(self, params) -> Any:
        """Bools like `params_of(variables)`: False for frozen weights (the VT-CLIP encoders)."""
        if self._real_fusion:
            fmask = _fusion_module().trainable_mask(self.config.fusion, params["fusion"])
        else:
            fmask = jax.tree_util.tree_map(lambda _: True, params["fusion"])
        return {"fusion": fmask, "head": jax.tree_util.tree_map(lambda _: True, params["head"])}


def temporal_ensemble_init(batch: int, window: int, action_dim: int) -> dict:
    """The empty state of `temporal_ensemble_step` for `batch` worlds and windows of `window`
    actions: {"sum": (batch, window, action_dim), "weight": (batch, window)} zeros, index j the
    step j ahead of the next one to execute."""
    return {
        "sum": jnp.zeros((batch, window, action_dim), jnp.float32),
        "weight": jnp.zeros((batch, window), jnp.float32),
    }


def temporal_ensemble_step(state: dict, window_actions: Array, coeff: float) -> tuple[dict, Array]:
    """One control step of ACT's temporal ensembling (Zhao et al. 2023, Alg. 2; LeRobot's
    `ACTTemporalEnsembler`): `window_actions` (B, window, A), predicted now for this step and the
    next window - 1, join the predictions made earlier; the action for this step is returned,
    (B, A), the average of every prediction made for it, the i-th oldest weighted exp(-coeff i)
    (coeff > 0 favours the older ones, the original's 0.01).

    Pure and exact: a prediction made k steps before the step it is executed at has index
    i = n - 1 - k among that step's n predictions, so its weight exp(-coeff i) is proportional to
    exp(coeff k), and k is the prediction's index in its window; the state keeps, per step ahead,
    the sum of weighted predictions and of weights, shifted by one step per call.
    """
    window = window_actions.shape[1]
    if state["sum"].shape != window_actions.shape:
        raise ValueError(
            f"window_actions must be {tuple(state['sum'].shape)} like the ensemble "
            f"state, got {tuple(window_actions.shape)}"
        )
    w = jnp.exp(coeff * jnp.arange(window, dtype=jnp.float32))  # (window,)
    total = state["sum"] + w[None, :, None] * window_actions
    weight = state["weight"] + w[None]
    action = total[:, 0] / weight[:, :1]
    shift = lambda x: jnp.concatenate([x[:, 1:], jnp.zeros_like(x[:, :1])], axis=1)  # noqa: E731
    return {"sum": shift(total), "weight": shift(weight)}, action


@functools.lru_cache(maxsize=16)
def _jitted_head_init(head: str, head_config) -> Any:
    """The head's jitted ``init`` (rng, g, actions, proprio) -> variables, one per head config (a
    frozen dataclass whose list fields become tuples, `head_base.check_int_tuple`), so
    that the seeds and runs of one config compile it once (op by op, a tiny DP head took about 7 s
    per call on the 2-core CPU)."""
    module = heads.make_head(head, head_config)
    return jax.jit(lambda k, g, a, p: module.init(k, g, a, proprio=p))


def make_policy(config: PolicyConfig, fusion_module: nn.Module | None = None) -> Policy:
    return Policy(config, fusion_module)


def init_policy(config: PolicyConfig, rng: Array, example_obs: Mapping[str, Array]) -> dict:
    """Variables of `Policy(config)` (registry fusion). Use `Policy(...).init` for a custom one."""
    return Policy(config).init(rng, example_obs)
