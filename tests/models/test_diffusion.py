"""DDPM/DDIM schedules and samplers against independent NumPy computations of diffusers' formulas
and against an analytic Gaussian problem where the optimal epsilon-predictor is known."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.models import diffusion as D

# --- NumPy references (written from the papers / diffusers source, not from our module) ---------


def np_cosine_betas(n, max_beta=0.999, s=0.008):
    t = np.arange(n + 1, dtype=np.float64) / n
    abar = np.cos((t + s) / (1 + s) * np.pi / 2) ** 2
    return np.minimum(1 - abar[1:] / abar[:-1], max_beta)


def np_ddpm_step(acp, eps, t, prev_t, x, z, clip):
    a_t = acp[t]
    a_p = acp[prev_t] if prev_t >= 0 else 1.0
    beta_t = 1 - a_t / a_p
    x0 = (x - np.sqrt(1 - a_t) * eps) / np.sqrt(a_t)
    if clip is not None:
        x0 = np.clip(x0, -clip, clip)
    # Ho et al. 2020, eq. 7: mu~_t and beta~_t.
    mean = np.sqrt(a_p) * beta_t / (1 - a_t) * x0 + np.sqrt(1 - beta_t) * (1 - a_p) / (1 - a_t) * x
    var = (1 - a_p) / (1 - a_t) * beta_t
    return mean + (np.sqrt(max(var, 1e-20)) * z if t > 0 else 0.0)


def np_ddim_step(acp, eps, t, prev_t, x, z, eta, clip):
    a_t = acp[t]
    a_p = acp[prev_t] if prev_t >= 0 else 1.0
    x0 = (x - np.sqrt(1 - a_t) * eps) / np.sqrt(a_t)
    if clip is not None:
        x0 = np.clip(x0, -clip, clip)
    # Song et al. 2021, eq. 12 and 16.
    sigma = eta * np.sqrt((1 - a_p) / (1 - a_t)) * np.sqrt(1 - a_t / a_p)
    return np.sqrt(a_p) * x0 + np.sqrt(1 - a_p - sigma**2) * eps + sigma * z


# --- schedule ----------------------------------------------------------------------------------


def test_cosine_betas_match_numpy_formula():
    s = D.NoiseSchedule.create(100, "squaredcos_cap_v2")
    ref = np_cosine_betas(100)
    np.testing.assert_allclose(np.asarray(s.betas), ref, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(np.asarray(s.alphas_cumprod), np.cumprod(1 - ref), rtol=1e-5, atol=1e-9)
    # Hand-evaluated first beta: 1 - cos(0.018/1.008 pi/2)^2 / cos(0.008/1.008 pi/2)^2.
    b0 = 1 - math.cos(0.018 / 1.008 * math.pi / 2) ** 2 / math.cos(0.008 / 1.008 * math.pi / 2) ** 2
    assert abs(float(s.betas[0]) - b0) < 1e-8
    assert 6.2e-4 < float(s.betas[0]) < 6.4e-4
    assert float(s.betas[-1]) == pytest.approx(0.999)  # capped at max_beta
    assert float(s.alphas_cumprod[-1]) < 1e-6  # x_N is pure noise
    assert np.all(np.diff(np.asarray(s.alphas_cumprod)) < 0)


@pytest.mark.parametrize("name", ["linear", "scaled_linear"])
def test_linear_schedules(name):
    s = D.NoiseSchedule.create(50, name, 1e-4, 2e-2)
    if name == "linear":
        ref = 1e-4 + (2e-2 - 1e-4) * np.arange(50) / 49
    else:
        ref = (1e-2 + (math.sqrt(2e-2) - 1e-2) * np.arange(50) / 49) ** 2
    np.testing.assert_allclose(np.asarray(s.betas), ref, rtol=1e-5)


def test_bad_schedule_name():
    with pytest.raises(ValueError, match="beta_schedule='cosine'"):
        D.make_betas(10, "cosine")


def test_inference_timesteps_leading():
    assert D.inference_timesteps(100, 10).tolist() == list(range(90, -1, -10))
    assert D.inference_timesteps(100, 100).tolist() == list(range(99, -1, -1))
    assert D.inference_timesteps(100, 3).tolist() == [66, 33, 0]
    with pytest.raises(ValueError, match="num_inference_steps=0"):
        D.inference_timesteps(100, 0)


def test_add_noise():
    s = D.NoiseSchedule.create(100)
    rng = np.random.default_rng(0)
    x0, z = rng.normal(size=(2, 4, 8, 3)).astype(np.float32)
    t = np.array([0, 17, 50, 99])
    acp = np.cumprod(1 - np_cosine_betas(100))[t][:, None, None]
    ref = np.sqrt(acp) * x0 + np.sqrt(1 - acp) * z
    np.testing.assert_allclose(np.asarray(D.add_noise(s, x0, z, t)), ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("n_inf", [100, 10])
@pytest.mark.parametrize("t_index", [0, 3, -1])
def test_ddpm_step_matches_numpy(n_inf, t_index):
    s = D.NoiseSchedule.create(100)
    acp = np.cumprod(1 - np_cosine_betas(100))
    ts = D.inference_timesteps(100, n_inf)
    t = int(ts[t_index])
    prev = t - 100 // n_inf
    rng = np.random.default_rng(t)
    x, eps, z = 1.5 * rng.normal(size=(3, 5, 7)).astype(np.float32)  # big enough to clip
    for clip in (1.0, None):
        got = D.ddpm_step(s, eps, jnp.int32(t), jnp.int32(prev), x, z, clip_range=clip)
        ref = np_ddpm_step(acp, eps, t, prev, x, z, clip)
        np.testing.assert_allclose(np.asarray(got), ref, rtol=2e-4, atol=2e-4)


@pytest.mark.parametrize("eta", [0.0, 0.7])
@pytest.mark.parametrize("t", [90, 40, 0])
def test_ddim_step_matches_numpy(eta, t):
    s = D.NoiseSchedule.create(100)
    acp = np.cumprod(1 - np_cosine_betas(100))
    prev = t - 10
    rng = np.random.default_rng(t + 1)
    x, eps, z = 1.5 * rng.normal(size=(3, 5, 7)).astype(np.float32)
    for clip in (1.0, None):
        got = D.ddim_step(s, eps, jnp.int32(t), jnp.int32(prev), x, z, eta=eta, clip_range=clip)
        ref = np_ddim_step(acp, eps, t, prev, x, z, eta, clip)
        np.testing.assert_allclose(np.asarray(got), ref, rtol=2e-4, atol=2e-4)


# --- samplers on a Gaussian data distribution with the exact epsilon-predictor -------------------
# x0 ~ N(mu, diag(sd^2)); x_t = sqrt(a) x0 + sqrt(1-a) e  =>  E[e | x_t] =
# sqrt(1-a) (x_t - sqrt(a) mu) / (a sd^2 + 1 - a). Every sampler step is then affine-Gaussian in x,
# so the exact law of the sampler output is N(m, v) with (m, v) propagated below in NumPy.

MU = np.array([0.3, -0.2])
SD = np.array([0.2, 0.5])


def _eps_fn(schedule):
    mu, sd = jnp.asarray(MU, jnp.float32), jnp.asarray(SD, jnp.float32)

    def eps(x, t):
        a = schedule.alphas_cumprod[t]
        return jnp.sqrt(1 - a) * (x - jnp.sqrt(a) * mu) / (a * sd**2 + 1 - a)

    return eps


def _np_propagate(n_train, sampler, n_inf, eta=0.0):
    acp = np.cumprod(1 - np_cosine_betas(n_train))
    m, v = np.zeros(2), np.ones(2)
    ratio = n_train // n_inf
    for t in range(ratio * (n_inf - 1), -1, -ratio):
        a = acp[t]
        a_p = acp[t - ratio] if t - ratio >= 0 else 1.0
        den = a * SD**2 + 1 - a
        # eps = e1 x + e0 ; x0 = (x - sqrt(1-a) eps) / sqrt(a) = k1 x + k0
        e1, e0 = np.sqrt(1 - a) / den, -np.sqrt(1 - a) * np.sqrt(a) * MU / den
        k1, k0 = (1 - np.sqrt(1 - a) * e1) / np.sqrt(a), -np.sqrt(1 - a) * e0 / np.sqrt(a)
        if sampler == "ddpm":
            beta_t = 1 - a / a_p
            c_x0 = np.sqrt(a_p) * beta_t / (1 - a)
            c_x = np.sqrt(1 - beta_t) * (1 - a_p) / (1 - a)
            noise_var = (1 - a_p) / (1 - a) * beta_t if t > 0 else 0.0
            A, b = c_x0 * k1 + c_x, c_x0 * k0
        else:
            sig2 = eta**2 * (1 - a_p) / (1 - a) * (1 - a / a_p)
            c_e = np.sqrt(1 - a_p - sig2)
            A, b = np.sqrt(a_p) * k1 + c_e * e1, np.sqrt(a_p) * k0 + c_e * e0
            noise_var = sig2
        m, v = A * m + b, A**2 * v + noise_var
    return m, np.sqrt(v)


N_SAMPLES = 40000


@pytest.mark.parametrize(
    "sampler,n_inf,eta",
    [("ddpm", 100, 0.0), ("ddpm", 10, 0.0), ("ddim", 10, 0.0), ("ddim", 100, 0.0), ("ddim", 10, 1.0)],
)
def test_sampler_law_matches_exact_propagation(sampler, n_inf, eta):
    s = D.NoiseSchedule.create(100)
    x = jax.random.normal(jax.random.key(0), (N_SAMPLES, 2))
    run = jax.jit(
        lambda x, k: D.sample_loop(
            s, _eps_fn(s), x, k, sampler=sampler, num_inference_steps=n_inf, eta=eta, clip_range=None
        )
    )
    y = np.asarray(run(x, jax.random.key(1)), np.float64)
    m, sd = _np_propagate(100, sampler, n_inf, eta)
    se = sd / math.sqrt(N_SAMPLES)
    assert np.all(np.abs(y.mean(0) - m) < 5 * se + 1e-4), (y.mean(0), m)
    np.testing.assert_allclose(y.std(0), sd, rtol=0.025)
    assert np.all(np.isfinite(y))


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_samplers_reach_target_law_when_fine(sampler):
    # With 1000 steps the discretization error is small: both samplers give N(MU, SD^2).
    s = D.NoiseSchedule.create(1000)
    x = jax.random.normal(jax.random.key(2), (N_SAMPLES, 2))
    run = jax.jit(lambda x, k: D.sample_loop(s, _eps_fn(s), x, k, sampler=sampler, clip_range=None))
    y = np.asarray(run(x, jax.random.key(3)), np.float64)
    assert np.all(np.abs(y.mean(0) - MU) < 5 * SD / math.sqrt(N_SAMPLES) + 2e-3), y.mean(0)
    np.testing.assert_allclose(y.std(0), SD, rtol=0.03)


def test_ddpm_and_ddim_agree_in_distribution():
    s = D.NoiseSchedule.create(100)
    x = jax.random.normal(jax.random.key(4), (N_SAMPLES, 2))
    out = {}
    for sampler, n in (("ddpm", 100), ("ddim", 100)):
        out[sampler] = np.asarray(
            D.sample_loop(s, _eps_fn(s), x, jax.random.key(5), sampler=sampler, num_inference_steps=n, clip_range=None)
        )
    assert out["ddpm"].shape == out["ddim"].shape == (N_SAMPLES, 2)
    np.testing.assert_allclose(out["ddpm"].mean(0), out["ddim"].mean(0), atol=0.01)
    np.testing.assert_allclose(out["ddpm"].std(0), out["ddim"].std(0), rtol=0.05)
    np.testing.assert_allclose(out["ddim"].std(0), SD, rtol=0.05)


def test_clip_sample_bounds_x0_prediction():
    # A predictor that claims eps = 0 everywhere makes x0 = x_t / sqrt(abar_t), huge at large t;
    # with clipping the final DDIM sample equals the clipped x0 of the last step.
    s = D.NoiseSchedule.create(100)
    x = 3.0 * jnp.ones((4, 2))
    y = D.sample_loop(
        s, lambda x, t: jnp.zeros_like(x), x, jax.random.key(0), sampler="ddim", num_inference_steps=10, clip_range=1.0
    )
    assert np.all(np.abs(np.asarray(y)) <= 1.0 + 1e-6)


def test_bad_sampler_name():
    s = D.NoiseSchedule.create(10)
    with pytest.raises(ValueError, match="sampler='euler'"):
        D.sample_loop(s, lambda x, t: x, jnp.zeros((1, 2)), jax.random.key(0), sampler="euler")
