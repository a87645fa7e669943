"""DDPM / DDIM noise schedules and samplers, and the Diffusion Policy head ("dp").

The schedule and the two update rules follow HuggingFace diffusers (v0.2x), which diffusion_policy
and LeRobot use:
  - betas: `betas_for_alpha_bar` (scheduling_ddpm.py) for "squaredcos_cap_v2" (Nichol & Dhariwal
    2021): beta_i = min(1 - abar((i+1)/N) / abar(i/N), max_beta), abar(t) = cos((t+s)/(1+s) pi/2)^2,
    s = 0.008, max_beta = 0.999; "linear" and "scaled_linear" as diffusers.
  - DDPMScheduler.step, prediction_type "epsilon" (or "sample"), variance_type "fixed_small",
    clip_sample to [-r, r];
  - DDIMScheduler.step with set_alpha_to_one=True, steps_offset=0, eta configurable (paper 0);
  - inference timesteps with spacing "leading": t_k = k * (N // n), k = n-1..0, and the previous
    timestep t - N // n (negative means "before the first step", alpha_cumprod_prev = 1).
Both samplers run the whole reverse chain in one `lax.scan`.

The "dp" head wraps `ConditionalUnet1D`: the condition is g (B, T_o, D_g) flattened to
(B, T_o * D_g) (diffusion_policy's `obs_as_global_cond`), training is epsilon regression with the
timestep uniform in [0, N), sampling starts from N(0, I) of shape (B, horizon, action_dim).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from rgbs_jax.models import head_base as base
from rgbs_jax.models import precision
from rgbs_jax.models.unet1d import CONV1D, ConditionalUnet1D, film_obs_part, film_step_part

Array = jax.Array

BETA_SCHEDULES = ("squaredcos_cap_v2", "linear", "scaled_linear")
SAMPLERS = ("ddpm", "ddim")
PREDICTION_TYPES = ("epsilon", "sample")


# ---------------------------------------------------------------------------------------------
# Schedule
# ---------------------------------------------------------------------------------------------


def betas_for_alpha_bar(num_timesteps: int, max_beta: float = 0.999) -> np.ndarray:
    """diffusers' cosine ("squaredcos_cap_v2") betas, float64 (N,)."""

    def alpha_bar(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    return np.array(
        [
            min(1 - alpha_bar((i + 1) / num_timesteps) / alpha_bar(i / num_timesteps), max_beta)
            for i in range(num_timesteps)
        ],
        dtype=np.float64,
    )


def make_betas(
    num_timesteps: int, schedule: str = "squaredcos_cap_v2", beta_start: float = 1e-4, beta_end: float = 2e-2
) -> np.ndarray:
    """Betas (N,) for one of BETA_SCHEDULES, as diffusers builds them."""
    if schedule == "squaredcos_cap_v2":
        return betas_for_alpha_bar(num_timesteps)
    if schedule == "linear":
        return np.linspace(beta_start, beta_end, num_timesteps, dtype=np.float64)
    if schedule == "scaled_linear":
        return np.linspace(beta_start**0.5, beta_end**0.5, num_timesteps, dtype=np.float64) ** 2
    raise ValueError(f"unknown beta_schedule={schedule!r}; choose from {BETA_SCHEDULES}")


@flax.struct.dataclass
class NoiseSchedule:
    """Forward-process constants, float32 arrays of shape (N,)."""

    betas: Array
    alphas_cumprod: Array

    @property
    def num_timesteps(self) -> int:
        return self.betas.shape[0]

    @classmethod
    def create(
        cls, num_timesteps: int, schedule: str = "squaredcos_cap_v2", beta_start: float = 1e-4, beta_end: float = 2e-2
    ) -> NoiseSchedule:
        betas = make_betas(num_timesteps, schedule, beta_start, beta_end)
        # diffusers stores betas as float32 and takes the cumprod in float32; we take it in float64
        # and round once (differences ~1e-7 relative).
        acp = np.cumprod(1.0 - betas)
        return cls(jnp.asarray(betas, jnp.float32), jnp.asarray(acp, jnp.float32))


def add_noise(schedule: NoiseSchedule, x0: Array, noise: Array, t: Array) -> Array:
    """q(x_t | x_0): sqrt(abar_t) x0 + sqrt(1 - abar_t) noise. x0, noise (B, ...), t (B,) int."""
    acp = schedule.alphas_cumprod[t].reshape((-1,) + (1,) * (x0.ndim - 1))
    return jnp.sqrt(acp) * x0 + jnp.sqrt(1.0 - acp) * noise


def inference_timesteps(num_train_timesteps: int, num_inference_steps: int) -> np.ndarray:
    """diffusers' "leading" spacing (steps_offset 0): [(n-1) r, ..., r, 0], r = N // n; int32."""
    if not 1 <= num_inference_steps <= num_train_timesteps:
        raise ValueError(
            f"num_inference_steps={num_inference_steps} must be in [1, num_train_timesteps={num_train_timesteps}]"
        )
    ratio = num_train_timesteps // num_inference_steps
    return (np.arange(num_inference_steps) * ratio).round()[::-1].astype(np.int32)


def _alpha_prev(schedule: NoiseSchedule, prev_t: Array) -> Array:
    # set_alpha_to_one=True (DDIM) and DDPM's `self.one`: abar before step 0 is 1.
    return jnp.where(prev_t >= 0, schedule.alphas_cumprod[jnp.maximum(prev_t, 0)], 1.0)


def _pred_x0(sample, model_output, acp_t, prediction_type, clip_range):
    if prediction_type == "epsilon":
        x0 = (sample - jnp.sqrt(1.0 - acp_t) * model_output) / jnp.sqrt(acp_t)
        eps = model_output
    elif prediction_type == "sample":
        x0 = model_output
        eps = (sample - jnp.sqrt(acp_t) * x0) / jnp.sqrt(1.0 - acp_t)
    else:
        raise ValueError(f"unknown prediction_type={prediction_type!r}; choose from {PREDICTION_TYPES}")
    if clip_range is not None:
        x0 = jnp.clip(x0, -clip_range, clip_range)
    return x0, eps


def ddpm_step(
    schedule: NoiseSchedule,
    model_output: Array,
    t: Array,
    prev_t: Array,
    sample: Array,
    noise: Array,
    *,
    prediction_type: str = "epsilon",
    clip_range: float | None = 1.0,
) -> Array:
    """One DDPMScheduler.step (variance "fixed_small"): x_t -> x_{prev_t}. t, prev_t int scalars."""
    acp_t = schedule.alphas_cumprod[t]
    acp_prev = _alpha_prev(schedule, prev_t)
    beta_prod_t, beta_prod_prev = 1.0 - acp_t, 1.0 - acp_prev
    alpha_t = acp_t / acp_prev
    beta_t = 1.0 - alpha_t
    x0, _ = _pred_x0(sample, model_output, acp_t, prediction_type, clip_range)
    # Ho et al. eq. (7): posterior mean of q(x_{t-1} | x_t, x_0).
    mean = (jnp.sqrt(acp_prev) * beta_t / beta_prod_t) * x0 + (
        jnp.sqrt(alpha_t) * beta_prod_prev / beta_prod_t
    ) * sample
    variance = jnp.maximum(beta_prod_prev / beta_prod_t * beta_t, 1e-20)  # fixed_small
    return mean + jnp.where(t > 0, jnp.sqrt(variance), 0.0) * noise


def ddim_step(
    schedule: NoiseSchedule,
    model_output: Array,
    t: Array,
    prev_t: Array,
    sample: Array,
    noise: Array,
    *,
    eta: float = 0.0,
    prediction_type: str = "epsilon",
    clip_range: float | None = 1.0,
) -> Array:
    """One DDIMScheduler.step (Song et al. eq. 12): x_t -> x_{prev_t}."""
    acp_t = schedule.alphas_cumprod[t]
    acp_prev = _alpha_prev(schedule, prev_t)
    beta_prod_t, beta_prod_prev = 1.0 - acp_t, 1.0 - acp_prev
    x0, eps = _pred_x0(sample, model_output, acp_t, prediction_type, clip_range)
    variance = beta_prod_prev / beta_prod_t * (1.0 - acp_t / acp_prev)
    std = eta * jnp.sqrt(variance)
    # use_clipped_model_output=False (diffusers' default): eps is the raw prediction.
    direction = jnp.sqrt(jnp.maximum(1.0 - acp_prev - std**2, 0.0)) * eps
    prev = jnp.sqrt(acp_prev) * x0 + direction
    return prev + std * noise if eta > 0 else prev


def sample_loop(
    schedule: NoiseSchedule,
    model_fn: Callable[[Array, Array], Array],
    x_init: Array,
    rng: Array,
    *,
    sampler: str = "ddpm",
    num_inference_steps: int | None = None,
    eta: float = 0.0,
    prediction_type: str = "epsilon",
    clip_range: float | None = 1.0,
    unroll: int = 1,
    per_step=None,
    step_noise: Array | None = None,
) -> Array:
    """Run the reverse chain from x_init (pure noise, any shape) to a sample, in one lax.scan.

    Args:
      model_fn: (x_t (same shape as x_init), t int32 scalar) -> model output (same shape).
      sampler: "ddpm" or "ddim"; num_inference_steps (static) defaults to the training steps N.
      unroll: steps per iteration of the compiled loop (`lax.scan`'s unroll; the same result):
        more gives XLA whole chains of steps to schedule and launch at once, at the cost of
        compilation time.
      per_step: None, or a function of the chain's timesteps (n,) returning a pytree with a
        leading axis of n; then `model_fn(x_t, t, per_step_k)` gets step k's slice.
      step_noise: None (each step's noise drawn from `rng`), or the n steps' noise (n, *x_init.shape)
        given (`step_noises(rng, ...)` draws what `rng` would give; rng is then unused).
    Returns:
      The final sample, shape of x_init.
    """
    n_train = schedule.num_timesteps
    n = n_train if num_inference_steps is None else num_inference_steps
    ts = inference_timesteps(n_train, n)
    prev_ts = ts - n_train // n
    if sampler == "ddpm":
        step = lambda out, t, p, x, z: ddpm_step(  # noqa: E731
            schedule, out, t, p, x, z, prediction_type=prediction_type, clip_range=clip_range
        )
    elif sampler == "ddim":
        step = lambda out, t, p, x, z: ddim_step(  # noqa: E731
            schedule, out, t, p, x, z, eta=eta, prediction_type=prediction_type, clip_range=clip_range
        )
    else:
        raise ValueError(f"unknown sampler={sampler!r}; choose from {SAMPLERS}")
    if step_noise is None:
        keys = jax.random.split(rng, n)
    elif tuple(step_noise.shape) != (n, *x_init.shape):
        raise ValueError(
            f"step_noise must have shape (num_inference_steps, *x_init.shape) = "
            f"{(n, *x_init.shape)}, got {tuple(step_noise.shape)}"
        )

    extra = None if per_step is None else per_step(jnp.asarray(ts))

    def body(x, inp):
        t, p, z, e = inp
        out = model_fn(x, t) if per_step is None else model_fn(x, t, e)
        noise = jax.random.normal(z, x.shape, x.dtype) if step_noise is None else z
        return step(out, t, p, x, noise), None

    zs = keys if step_noise is None else step_noise.astype(x_init.dtype)
    x, _ = jax.lax.scan(
        body, x_init, (jnp.asarray(ts), jnp.asarray(prev_ts), zs, extra), unroll=max(1, min(int(unroll), n))
    )
    return x


def step_noises(rng: Array, shape, num_steps: int, dtype=jnp.float32) -> Array:
    """(num_steps, *shape) standard normal draws: the noise `sample_loop` draws from `rng` at each
    of its num_steps steps (the same bits), for passing it in as `step_noise`."""
    return jax.vmap(lambda k: jax.random.normal(k, tuple(shape), dtype))(jax.random.split(rng, num_steps))


# ---------------------------------------------------------------------------------------------
# Head
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DiffusionConfig(base.HeadConfig):
    """Diffusion Policy head. Defaults: the paper's DP (App. E, Table 6)."""

    action_dim: int = rc.NUM_JOINTS
    horizon: int = 24
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    cond_predict_scale: bool = True
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 1e-4
    beta_end: float = 2e-2
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    sampler: str = "ddpm"
    num_inference_steps: int | None = None  # None: num_train_timesteps
    ddim_eta: float = 0.0
    dtype: str = "float32"  # U-Net computation dtype (models.precision)
    sampler_unroll: int = 1  # denoising steps per iteration of the sampling loop
    conv1d: str = "xla"  # "xla" | "patches": how the U-Net's convs are computed
    hoist_conditioning: bool = False  # sampling: step MLP and FiLM projections out of the loop
    inference_weights: str = "dtype"  # "dtype" | "int8": how inference stores the U-Net's weights

    def __post_init__(self):
        super().__post_init__()
        precision.check_dtype("DiffusionConfig", self.dtype)
        precision.check_weight_format("DiffusionConfig", self.inference_weights)
        if self.conv1d not in CONV1D:
            raise ValueError(f"DiffusionConfig.conv1d must be one of {list(CONV1D)}, got conv1d={self.conv1d!r}")
        base.check_int_tuple(self, "down_dims")
        for f in ("kernel_size", "n_groups", "step_embed_dim", "num_train_timesteps", "sampler_unroll"):
            base.check_positive_int(self, f)
        if self.kernel_size % 2 == 0:
            raise ValueError(
                f"DiffusionConfig.kernel_size must be odd (same padding), got kernel_size={self.kernel_size}"
            )
        if self.step_embed_dim % 2 or self.step_embed_dim < 4:
            raise ValueError(
                f"DiffusionConfig.step_embed_dim must be even and >= 4, got step_embed_dim={self.step_embed_dim}"
            )
        bad = [d for d in self.down_dims if d % self.n_groups]
        if bad:
            raise ValueError(
                f"DiffusionConfig.down_dims entries must be divisible by n_groups="
                f"{self.n_groups} (GroupNorm), got down_dims={self.down_dims}"
            )
        k = 2 ** (len(self.down_dims) - 1)
        if self.horizon % k:
            raise ValueError(
                f"DiffusionConfig.horizon must be divisible by 2**(len(down_dims)-1)"
                f"={k} (the U-Net halves it per level). Got horizon={self.horizon} "
                f"and down_dims={self.down_dims}"
            )
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ValueError(
                f"DiffusionConfig.beta_schedule must be one of {BETA_SCHEDULES}, got "
                f"beta_schedule={self.beta_schedule!r}"
            )
        if self.prediction_type not in PREDICTION_TYPES:
            raise ValueError(
                f"DiffusionConfig.prediction_type must be one of {PREDICTION_TYPES},"
                f" got prediction_type={self.prediction_type!r}"
            )
        if self.sampler not in SAMPLERS:
            raise ValueError(f"DiffusionConfig.sampler must be one of {SAMPLERS}, got sampler={self.sampler!r}")
        n = self.num_inference_steps
        if n is not None and (
            isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= self.num_train_timesteps
        ):
            raise ValueError(
                f"DiffusionConfig.num_inference_steps must be None or an int in "
                f"[1, num_train_timesteps={self.num_train_timesteps}], got "
                f"num_inference_steps={n!r}"
            )
        base.check_nonneg_float(self, "ddim_eta")
        if not isinstance(self.hoist_conditioning, bool):
            raise ValueError(
                f"DiffusionConfig.hoist_conditioning must be true or false, got "
                f"hoist_conditioning={self.hoist_conditioning!r}"
            )
        if not self.clip_sample_range > 0:
            raise ValueError(
                f"DiffusionConfig.clip_sample_range must be > 0, got clip_sample_range={self.clip_sample_range!r}"
            )


class DiffusionHead(base.Head):
    """Diffusion Policy: epsilon-predicting conditional U-Net, DDPM training, DDPM/DDIM sampling.

    Variables: {"params": U-Net params}. The condition is g flattened over the obs steps.
    """

    config_cls = DiffusionConfig
    name = "dp"

    def __init__(self, config: DiffusionConfig | None = None):
        super().__init__(config)
        c = self.config
        self.module = ConditionalUnet1D(
            input_dim=c.action_dim,
            down_dims=c.down_dims,
            kernel_size=c.kernel_size,
            n_groups=c.n_groups,
            step_embed_dim=c.step_embed_dim,
            cond_predict_scale=c.cond_predict_scale,
            dtype=precision.array_dtype(c.dtype),
            conv1d=c.conv1d,
        )
        self.schedule = NoiseSchedule.create(c.num_train_timesteps, c.beta_schedule, c.beta_start, c.beta_end)

    @property
    def _clip(self):
        return self.config.clip_sample_range if self.config.clip_sample else None

    def init(self, rng, g, actions=None, *, proprio=None):
        self._check_g(g)
        B = g.shape[0]
        x = jnp.zeros((B, self.config.horizon, self.config.action_dim), jnp.float32)
        # jit: eager Flax init runs op by op (seconds at tiny sizes on a CPU).
        return jax.jit(lambda r, x, c: self.module.init({"params": r}, x, jnp.zeros((B,), jnp.int32), c))(
            rng, x, g.reshape(B, -1)
        )

    def predict(self, variables, noisy_actions: Array, t: Array, g: Array) -> Array:
        """Network output for noisy_actions (B, horizon, A) at timesteps t (B,) given g."""
        return self.module.apply(variables, noisy_actions, t, g.reshape(g.shape[0], -1))

    def loss(self, variables, g, actions, rng, train=True, *, proprio=None, action_is_pad=None):
        """Denoising loss: MSE between the U-Net output and the noise (or x0), t ~ U[0, N).

        g (B, T_o, D_g), actions (B, horizon, A) -> (loss, {"loss", "mse"}).
        """
        self._check_g(g)
        self._check_actions(g, actions, action_is_pad)
        B = g.shape[0]
        k_noise, k_t = jax.random.split(rng)
        noise = jax.random.normal(k_noise, actions.shape, actions.dtype)
        t = jax.random.randint(k_t, (B,), 0, self.config.num_train_timesteps)
        noisy = add_noise(self.schedule, actions, noise, t)
        pred = self.predict(variables, noisy, t, g)
        target = noise if self.config.prediction_type == "epsilon" else actions
        loss = base.masked_mean((pred - target) ** 2, action_is_pad)
        return loss, {"loss": loss, "mse": loss}

    @property
    def uses_step_noise(self) -> bool:
        """Whether a denoising step adds noise (DDPM, DDIM with eta > 0) or only the start is
        random (DDIM with eta = 0)."""
        return self.config.sampler == "ddpm" or self.config.ddim_eta > 0

    def sampler_noise(self, rng, batch: int) -> dict[str, Array]:
        """The Gaussian noise `sample` draws from `rng` (the same values), for passing it in as
        `sample(..., noise=...)`: {"init": (B, horizon, A)} and, when a step adds noise
        (`uses_step_noise`), {"steps": (num_inference_steps, B, horizon, A)}."""
        c = self.config
        shape = (batch, c.horizon, c.action_dim)
        k_init, k_loop = jax.random.split(rng)
        out = {"init": jax.random.normal(k_init, shape, jnp.float32)}
        if self.uses_step_noise:
            n = c.num_inference_steps or c.num_train_timesteps
            out["steps"] = step_noises(k_loop, shape, n)
        return out

    def sample(self, variables, g, rng, *, proprio=None, noise=None):
        """Reverse diffusion from N(0, I): g (B, T_o, D_g) -> actions (B, horizon, A).

        The last update (t = 0, abar_prev = 1) returns the x0 estimate itself, so with clip_sample
        the actions lie in [-clip_sample_range, clip_sample_range]. rng: initial noise and the
        DDPM (or eta > 0 DDIM) step noise; or `noise` (`sampler_noise`'s dict) given, and rng
        unused (an ONNX graph has no keyed random numbers: the noise is one of its inputs).
        """
        self._check_g(g)
        c = self.config
        B = g.shape[0]
        shape = (B, c.horizon, c.action_dim)
        step_noise = None
        if noise is None:
            k_init, k_loop = jax.random.split(rng)
            x = jax.random.normal(k_init, shape, jnp.float32)
        else:
            want = {"init", "steps"} if self.uses_step_noise else {"init"}
            if set(noise) != want or tuple(noise["init"].shape) != shape:
                raise ValueError(
                    f"noise must be {{{', '.join(sorted(want))}}} with init of shape {shape} "
                    f"(sampler {c.sampler!r}, ddim_eta {c.ddim_eta}), got "
                    f"{ {k: tuple(v.shape) for k, v in noise.items()} }"
                )
            x, k_loop = noise["init"].astype(jnp.float32), None
            step_noise = noise.get("steps")
            if step_noise is None:  # DDIM, eta = 0: the steps add no noise
                n = c.num_inference_steps or c.num_train_timesteps
                step_noise = jnp.zeros((n, *shape), jnp.float32)
        cond = g.reshape(B, -1)
        kw = dict(
            sampler=c.sampler,
            num_inference_steps=c.num_inference_steps,
            eta=c.ddim_eta,
            prediction_type=c.prediction_type,
            clip_range=self._clip,
            unroll=c.sampler_unroll,
            step_noise=step_noise,
        )
        if not c.hoist_conditioning:
            model_fn = lambda x_t, t: self.module.apply(  # noqa: E731
                variables, x_t, jnp.full((B,), t, jnp.int32), cond
            )
            return sample_loop(self.schedule, model_fn, x, k_loop, **kw)
        # The FiLM projections' step part for every timestep and observation part once, before
        # the chain (`unet1d.film_tables`); each step adds the two.
        params = variables["params"]
        per_obs = film_obs_part(self.module, params, cond)

        def model_fn(x_t, t, step_part):
            film = {k: step_part[k][None, :] + per_obs[k] for k in step_part}
            return self.module.apply(variables, x_t, None, None, film=film)

        per_step = lambda ts: film_step_part(self.module, params, ts)  # noqa: E731
        return sample_loop(self.schedule, model_fn, x, k_loop, per_step=per_step, **kw)
