"""render_saliency against a direct NumPy evaluation of Eq. 4 and analytic cases."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.saliency import (
    RENDERERS,
    CameraParams,
    contact_amplitude_sigma,
    intrinsics_matrix,
    project_points,
    render_saliency,
    render_saliency_dense,
    render_saliency_views,
)
from rgbs_jax.saliency.gaussian import MODES

H, W = 20, 28


def numpy_eq4(uv, valid, force, height, width, sigma_min=4.0, sigma_max=12.0, gamma=1.0, f_limit=1.0, mode="force"):
    """Paper Eq. 4 (+ App. A.1 Eq. 6), pixel by pixel and contact by contact, in float64."""
    out = np.zeros((height, width))
    f_limit = np.broadcast_to(np.asarray(f_limit, np.float64), np.shape(force))
    for i in range(len(force)):
        if not valid[i] or not force[i] > 0:
            continue
        fn = math.tanh(gamma * force[i] / f_limit[i])
        if mode == "force":
            amp, sigma = fn, sigma_min + fn * (sigma_max - sigma_min)
        else:
            amp, sigma = 1.0, sigma_min
        for v in range(height):
            for u in range(width):
                d2 = (u - uv[i][0]) ** 2 + (v - uv[i][1]) ** 2
                out[v, u] = max(out[v, u], amp * math.exp(-d2 / (2 * sigma**2)))
    return out


def _random_contacts(rng, m, height=H, width=W):
    uv = rng.uniform([-3, -3], [width + 3, height + 3], size=(m, 2)).astype(np.float32)
    valid = rng.uniform(size=m) < 0.8
    force = rng.exponential(1.0, size=m).astype(np.float32)
    force[rng.uniform(size=m) < 0.15] = 0.0
    force[rng.uniform(size=m) < 0.05] *= -1.0
    return uv, valid, force


@pytest.mark.parametrize("mode", ["force", "binary"])
@pytest.mark.parametrize("m", [1, 7, 40])
def test_matches_numpy_eq4(mode, m):
    rng = np.random.default_rng(m)
    uv, valid, force = _random_contacts(rng, m)
    kw = dict(height=H, width=W, sigma_min=1.5, sigma_max=4.0, gamma=1.3, f_limit=2.0, mode=mode)
    expected = numpy_eq4(uv, valid, force, **kw)
    got = render_saliency(uv, jnp.asarray(valid), force, **kw)
    dense = render_saliency_dense(uv, jnp.asarray(valid), force, **kw)
    assert got.shape == (H, W) and got.dtype == jnp.float32
    np.testing.assert_allclose(got, expected, atol=2e-6)
    np.testing.assert_allclose(dense, expected, atol=2e-6)
    assert float(got.min()) >= 0.0 and float(got.max()) <= 1.0


@pytest.mark.parametrize("contacts_per_step", [1, 3, 16, 64])
def test_result_does_not_depend_on_contacts_per_step(contacts_per_step):
    rng = np.random.default_rng(5)
    uv, valid, force = _random_contacts(rng, 37)
    ref = render_saliency_dense(uv, jnp.asarray(valid), force, height=H, width=W)
    got = render_saliency(uv, jnp.asarray(valid), force, height=H, width=W, contacts_per_step=contacts_per_step)
    np.testing.assert_allclose(got, ref, atol=2e-6)


def test_sparse_contacts_in_a_batch_match_numpy_eq4():
    """Mostly inactive dense contacts (as in simulation), a different number drawn per map, several
    chunks: only the chunks holding drawn contacts are folded in, per map of a vmapped batch."""
    rng = np.random.default_rng(11)
    m, maps = 50, 4
    uvs, valids, forces = [], [], []
    for n_drawn in (0, 3, 9, 50):
        uv, _, force = _random_contacts(rng, m)
        force = np.abs(force) + 0.1
        drawn = np.zeros(m, bool)
        drawn[rng.choice(m, n_drawn, replace=False)] = True
        force[~drawn] = 0.0
        uvs.append(uv), valids.append(np.ones(m, bool)), forces.append(force)
    uv, valid, force = np.stack(uvs), np.stack(valids), np.stack(forces)
    fn = jax.jit(functools.partial(render_saliency, height=H, width=W, contacts_per_step=4))
    got = np.asarray(fn(uv, jnp.asarray(valid), force))
    assert got.shape == (maps, H, W)
    for b in range(maps):
        np.testing.assert_allclose(got[b], numpy_eq4(uv[b], valid[b], force[b], H, W), atol=2e-6, err_msg=str(b))
    assert np.all(got[0] == 0.0)


@pytest.mark.parametrize("renderer", RENDERERS)
def test_every_renderer_matches_numpy_eq4(renderer):
    """fold, reduce and the Pallas kernel (Pallas' interpreter on a CPU) draw the same maps: a batch
    with a different number of drawn contacts per map (none, some, all), at a width and height that
    are not powers of two (the kernel's padded tile is sliced off) and in both modes."""
    rng = np.random.default_rng(23)
    m, h, w = 37, 19, 27
    uvs, valids, forces = [], [], []
    for n_drawn in (0, 5, m):
        uv, valid, force = _random_contacts(rng, m, h, w)
        force = np.abs(force) + 0.1
        force[rng.permutation(m)[n_drawn:]] = 0.0
        uvs.append(uv), valids.append(np.ones(m, bool)), forces.append(force)
    uv, valid, force = np.stack(uvs), np.stack(valids), np.stack(forces)
    valid[1, :3] = False  # drawn-but-invalid contacts are dropped too
    for mode in MODES:
        kw = dict(height=h, width=w, sigma_min=1.5, sigma_max=4.0, gamma=1.3, f_limit=2.0, mode=mode)
        got = np.asarray(
            jax.jit(functools.partial(render_saliency, renderer=renderer, **kw))(uv, jnp.asarray(valid), force)
        )
        assert got.shape == (3, h, w)
        for b in range(3):
            np.testing.assert_allclose(
                got[b], numpy_eq4(uv[b], valid[b], force[b], **kw), atol=2e-6, err_msg=f"{renderer} {mode} map {b}"
            )
        assert np.all(got[0] == 0.0)


def test_max_not_sum_where_gaussians_overlap():
    uv = np.array([[10.0, 10.0], [10.0, 10.0], [12.0, 10.0]], np.float32)
    force = np.array([0.5, 0.5, 0.5], np.float32)
    s = render_saliency(uv, jnp.ones(3, bool), force, height=H, width=W, sigma_min=3.0, sigma_max=3.0)
    peak = math.tanh(0.5)
    np.testing.assert_allclose(s[10, 10], peak, rtol=1e-6)  # a sum would give > 2 * peak
    np.testing.assert_allclose(s[10, 11], peak * math.exp(-1 / 18), rtol=1e-6)
    np.testing.assert_allclose(s[10, 12], peak, rtol=1e-6)


def test_force_dependent_width_and_constant_width():
    uv = np.array([[14.0, 10.0]], np.float32)
    for force, sig_min, sig_max in [(0.3, 4.0, 12.0), (3.0, 4.0, 12.0), (1.0, 5.0, 5.0)]:
        s = render_saliency(
            uv,
            jnp.ones(1, bool),
            np.array([force], np.float32),
            height=H,
            width=W,
            sigma_min=sig_min,
            sigma_max=sig_max,
        )
        fn = math.tanh(force)
        sigma = sig_min + fn * (sig_max - sig_min)
        np.testing.assert_allclose(s[10, 14], fn, rtol=1e-6)
        np.testing.assert_allclose(s[10, 20], fn * math.exp(-36 / (2 * sigma**2)), rtol=1e-5)
        np.testing.assert_allclose(s[3, 14], fn * math.exp(-49 / (2 * sigma**2)), rtol=1e-5)


def test_tanh_saturation_and_gamma():
    uv = np.array([[5.0, 5.0]], np.float32)
    big = render_saliency(uv, jnp.ones(1, bool), np.array([1e4], np.float32), height=H, width=W)
    np.testing.assert_allclose(big[5, 5], 1.0, rtol=1e-7)
    amp, sigma = contact_amplitude_sigma(jnp.ones(3, bool), jnp.array([0.5, 2.0, 50.0]), gamma=2.0, f_limit=4.0)
    np.testing.assert_allclose(amp, np.tanh(2.0 * np.array([0.5, 2.0, 50.0]) / 4.0), rtol=1e-6)
    np.testing.assert_allclose(sigma, 4.0 + 8.0 * np.tanh(np.array([0.25, 1.0, 25.0])), rtol=1e-6)


def test_per_node_f_limit():
    uv = np.array([[5.0, 5.0], [20.0, 12.0]], np.float32)
    force = np.array([1.0, 1.0], np.float32)
    s = render_saliency(
        uv, jnp.ones(2, bool), force, height=H, width=W, sigma_min=2.0, sigma_max=2.0, f_limit=[0.5, 4.0]
    )
    np.testing.assert_allclose(s[5, 5], math.tanh(2.0), rtol=1e-6)
    np.testing.assert_allclose(s[12, 20], math.tanh(0.25), rtol=1e-6)


def test_zero_map_without_contacts_and_inactive_contacts_contribute_nothing():
    zero = render_saliency(jnp.zeros((0, 2)), jnp.zeros((0,), bool), jnp.zeros((0,)), height=H, width=W)
    assert zero.shape == (H, W) and float(jnp.abs(zero).max()) == 0.0
    for renderer in RENDERERS:  # batched too (reshaping (3, 2, 0) contacts once divided by zero)
        zero = render_saliency(
            jnp.zeros((3, 2, 0, 2)),
            jnp.zeros((3, 2, 0), bool),
            jnp.zeros((3, 2, 0)),
            height=H,
            width=W,
            renderer=renderer,
        )
        assert zero.shape == (3, 2, H, W) and zero.dtype == jnp.float32 and float(jnp.abs(zero).max()) == 0.0
    np.testing.assert_array_equal(
        render_saliency_dense(jnp.zeros((2, 0, 2)), jnp.zeros((2, 0), bool), jnp.zeros((2, 0)), height=H, width=W),
        np.zeros((2, H, W)),
    )
    uv = np.array([[5.0, 5.0], [15.0, 10.0], [25.0, 3.0], [1.0, 18.0]], np.float32)
    valid = np.array([True, False, True, True])
    force = np.array([1.0, 5.0, 0.0, -2.0], np.float32)
    for mode in ("force", "binary"):
        s = render_saliency(uv, jnp.asarray(valid), force, height=H, width=W, mode=mode)
        only = render_saliency(uv[:1], jnp.ones(1, bool), force[:1], height=H, width=W, mode=mode)
        np.testing.assert_array_equal(s, only)
    s = render_saliency(uv[1:], jnp.asarray(valid[1:]), force[1:], height=H, width=W)
    assert float(jnp.abs(s).max()) == 0.0
    # Non-finite positions of dropped contacts, and non-finite forces, do not poison the map.
    uv_bad = np.array([[np.nan, np.inf], [5.0, 5.0], [3.0, 3.0]], np.float32)
    s = render_saliency(
        uv_bad, jnp.array([False, True, True]), np.array([1.0, 1.0, np.nan], np.float32), height=H, width=W
    )
    assert bool(jnp.all(jnp.isfinite(s)))
    only = render_saliency(uv[1:2] * 0 + 5.0, jnp.ones(1, bool), force[:1], height=H, width=W)
    np.testing.assert_allclose(s, only, atol=0)


def test_binary_mode_ignores_force_magnitude():
    uv = np.array([[5.0, 5.0], [20.0, 12.0]], np.float32)
    s = render_saliency(
        uv, jnp.ones(2, bool), np.array([0.01, 100.0], np.float32), height=H, width=W, mode="binary", sigma_min=2.0
    )
    np.testing.assert_allclose([s[5, 5], s[12, 20]], [1.0, 1.0])
    np.testing.assert_allclose(s[5, 7], math.exp(-4 / 8), rtol=1e-6)
    np.testing.assert_allclose(s[12, 22], math.exp(-4 / 8), rtol=1e-6)


def test_leading_batch_axes_jit_and_vmap():
    rng = np.random.default_rng(9)
    worlds, cams, m = 3, 2, 12
    uv = rng.uniform(0, W, size=(worlds, cams, m, 2)).astype(np.float32)
    valid = rng.uniform(size=(worlds, cams, m)) < 0.9
    force = rng.exponential(size=(worlds, m)).astype(np.float32)  # shared over cameras
    render = functools.partial(render_saliency, height=H, width=W, sigma_min=2.0, sigma_max=5.0)
    # vmap over worlds (force mapped) and cameras (force broadcast), gamma traced under jit.
    per_cam = jax.vmap(lambda a, b, c, g: render(a, b, c, gamma=g), in_axes=(0, 0, None, None))
    f = jax.jit(jax.vmap(per_cam, in_axes=(0, 0, 0, None)))
    got = f(uv, valid, force, 1.5)
    batched = render(uv, valid, force[:, None, :], gamma=1.5)
    assert got.shape == batched.shape == (worlds, cams, H, W)
    np.testing.assert_allclose(got, batched, atol=1e-6)
    for w in range(worlds):
        for c in range(cams):
            ref = numpy_eq4(uv[w, c], valid[w, c], force[w], H, W, 2.0, 5.0, gamma=1.5)
            np.testing.assert_allclose(got[w, c], ref, atol=2e-6)


def test_render_saliency_views_matches_project_then_render():
    rng = np.random.default_rng(3)
    K = jnp.stack([intrinsics_matrix(20.0, 20.0, 13.5, 9.5), intrinsics_matrix(15.0, 16.0, 12.0, 10.0)])
    R = jnp.stack([jnp.eye(3), jnp.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])])
    t = jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.5]])
    cams = CameraParams(K, R, t)
    pts = jnp.asarray(rng.normal(size=(30, 3)) * 0.3 + np.array([0.0, 0.0, 1.5]), jnp.float32)
    force = jnp.asarray(rng.exponential(size=30), jnp.float32)
    views = jax.jit(functools.partial(render_saliency_views, height=H, width=W))(pts, force, cams)
    assert views.shape == (2, H, W)
    for c in range(2):
        uv, _, valid = project_points(pts, K[c], R[c], t[c], height=H, width=W)
        assert int(valid.sum()) >= 3
        ref = numpy_eq4(np.asarray(uv), np.asarray(valid), np.asarray(force), H, W)
        np.testing.assert_allclose(views[c], ref, atol=2e-6)
    # vmap over worlds.
    many = jax.vmap(functools.partial(render_saliency_views, cameras=cams, height=H, width=W))(
        jnp.stack([pts, pts + 0.05]), jnp.stack([force, force])
    )
    np.testing.assert_allclose(many[0], views, atol=1e-6)


def test_bad_inputs_are_refused():
    uv, valid, force = jnp.zeros((3, 2)), jnp.ones(3, bool), jnp.ones(3)
    with pytest.raises(ValueError, match="mode"):
        render_saliency(uv, valid, force, height=H, width=W, mode="sum")
    with pytest.raises(ValueError, match="sigma_max"):
        render_saliency(uv, valid, force, height=H, width=W, sigma_min=5.0, sigma_max=4.0)
    with pytest.raises(ValueError, match="sigma_min"):
        render_saliency(uv, valid, force, height=H, width=W, sigma_min=0.0)
    with pytest.raises(TypeError, match="sigma_min"):
        render_saliency(uv, valid, force, height=H, width=W, sigma_min=jnp.float32(4.0))
    with pytest.raises(ValueError, match="valid"):
        render_saliency(uv, jnp.ones(4, bool), force, height=H, width=W)
    with pytest.raises(TypeError, match="valid"):
        render_saliency(uv, jnp.ones(3), force, height=H, width=W)
    with pytest.raises(ValueError, match="uv"):
        render_saliency(jnp.zeros((3, 3)), valid, force, height=H, width=W)
    with pytest.raises(ValueError, match="f_limit"):
        render_saliency(uv, valid, force, height=H, width=W, f_limit=0.0)
    with pytest.raises(ValueError, match="f_limit"):
        render_saliency(uv, valid, force, height=H, width=W, f_limit=jnp.ones(5))
    with pytest.raises(ValueError, match="gamma"):
        render_saliency(uv, valid, force, height=H, width=W, gamma=-1.0)
    with pytest.raises(ValueError, match="width"):
        render_saliency(uv, valid, force, height=H, width=0)
    with pytest.raises(ValueError, match="contacts_per_step"):
        render_saliency(uv, valid, force, height=H, width=W, contacts_per_step=0)
    with pytest.raises(ValueError, match="renderer must be one of .* got 'triton'"):
        render_saliency(uv, valid, force, height=H, width=W, renderer="triton")
    with pytest.raises(ValueError, match="cameras"):
        render_saliency_views(
            jnp.zeros((3, 3)), force, CameraParams(jnp.eye(3), jnp.eye(3), jnp.zeros(3)), height=H, width=W
        )


def test_compiled_memory_is_not_o_hwm():
    m, h, w = 256, 64, 64
    args = (jnp.zeros((m, 2)), jnp.ones(m, bool), jnp.ones(m))
    compiled = jax.jit(functools.partial(render_saliency, height=h, width=w)).lower(*args).compile()
    stats = compiled.memory_analysis()
    if stats is None:
        pytest.skip("backend gives no memory analysis")
    dense_bytes = 4 * m * h * w  # what an (M, H, W) float32 intermediate would take
    assert stats.temp_size_in_bytes < dense_bytes / 16, stats


def test_sigma_reference_size_is_the_env_image_size():
    """The paper's sigmas are in pixels of its 224 px images: the saliency config (which the runtime
    imports without `envs`) states that size itself; it must stay the simulator's default size, and
    the sigmas scale with the image size from there."""
    from envs.robot.constants import IMAGE_SIZE
    from rgbs_jax.saliency.config import REFERENCE_IMAGE_SIZE, SaliencyConfig

    assert REFERENCE_IMAGE_SIZE == IMAGE_SIZE
    cfg = SaliencyConfig(scale_sigma_with_image=True)
    assert cfg.sigmas(IMAGE_SIZE) == (cfg.sigma_min, cfg.sigma_max)
    small = cfg.sigmas(IMAGE_SIZE // 2)
    assert small == pytest.approx((cfg.sigma_min / 2, cfg.sigma_max / 2))
    # The default (session 20): the paper's pixel widths at every image size.
    assert SaliencyConfig().sigmas(64) == (SaliencyConfig().sigma_min, SaliencyConfig().sigma_max)


def test_pallas_kernel_lowers_through_triton_for_a_gpu():
    """The Pallas renderer lowers to one Triton kernel for CUDA (lowered here, on any machine; the
    GPU runs compile and time it, `python -m rgbs_jax.bench.saliency`): every primitive the kernel
    uses has a Triton lowering, and it is not left to Mosaic GPU, the GPU default of newer jax.
    Nested vmaps (worlds x cameras, one argument unbatched) fold into the one kernel's map axis."""
    from rgbs_jax.saliency.pallas import batched_renderer  # pylint: disable=import-outside-toplevel

    sds = jax.ShapeDtypeStruct
    fn = jax.jit(batched_renderer(224, 224, interpret=False))
    text = (
        fn.trace(sds((8, 44, 2), jnp.float32), sds((8, 44), jnp.float32), sds((8, 44), jnp.float32))
        .lower(lowering_platforms=("cuda",))
        .as_text()
    )
    assert text.count("__gpu$xla.gpu.triton") == 1, text[:2000]
    assert "tensor<8x224x256xf32>" in text  # 14 blocks of 16 rows x 256 columns per map
    assert "grid_x = 8 : i32, grid_y = 14 : i32, grid_z = 1" in text
    axes = (0, 0, None)
    nested = jax.jit(jax.vmap(jax.vmap(batched_renderer(20, 28, interpret=False), in_axes=axes), in_axes=axes))
    text = (
        nested.trace(sds((4, 3, 2, 40, 2), jnp.float32), sds((4, 3, 2, 40), jnp.float32), sds((2, 40), jnp.float32))
        .lower(lowering_platforms=("cuda",))
        .as_text()
    )
    assert text.count("__gpu$xla.gpu.triton") == 1
    assert "grid_x = 24 : i32, grid_y = 2 : i32, grid_z = 1" in text  # 4 x 3 x 2 maps, 2 row blocks


def test_pallas_renderer_under_nested_vmap_matches_fold():
    rng = np.random.default_rng(4)
    uv = rng.uniform(-3, 30, size=(4, 3, 2, 40, 2)).astype(np.float32)
    valid = jnp.asarray(rng.uniform(size=(4, 3, 2, 40)) < 0.8)
    force = rng.exponential(1.0, size=(4, 3, 2, 40)).astype(np.float32)
    kw = dict(height=20, width=28)
    ref = render_saliency(uv, valid, force, renderer="fold", **kw)
    got = jax.jit(jax.vmap(jax.vmap(functools.partial(render_saliency, renderer="pallas", **kw))))(uv, valid, force)
    np.testing.assert_allclose(got, ref, atol=2e-6)
