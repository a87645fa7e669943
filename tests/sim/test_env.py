"""The simulated world: tasks load from the installed package, batched jit reset/step, shapes,
determinism, success tests, occlusion, joint/site order, and a rendered-image check of K, R, t."""

from __future__ import annotations

import importlib.resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.robot import constants as rc
from envs.tasks import TASKS, get_task
from rgbs_jax.sim import make_env
from rgbs_jax.sim.model import check_robot_layout, home_qpos, load_model

TASK_NAMES = sorted(TASKS)


def test_every_task_loads_from_the_package():
    # The XML travels inside the installed package (non-editable installs included).
    root = importlib.resources.files(envs)
    for name in TASK_NAMES:
        task = get_task(name)
        assert root.joinpath("xml", task.xml.name).is_file(), task.xml
        m = load_model(task)
        assert m.nu == rc.NUM_JOINTS and m.ncam == 2


def test_joint_actuator_site_and_camera_order():
    m = load_model(get_task("pick_place"))
    check_robot_layout(m)
    assert [m.joint(i).name for i in range(22)] == list(rc.JOINT_NAMES)
    assert rc.JOINT_NAMES[6:10] == ("index_mcp", "index_rot", "index_pip", "index_dip")
    assert rc.JOINT_NAMES[18:] == ("thumb_cmc", "thumb_axl", "thumb_mcp", "thumb_ipl")
    assert len(rc.TACTILE_NODE_NAMES) == 44 and len(set(rc.TACTILE_NODE_NAMES)) == 44
    assert sum(n.startswith(f) and "_tip_" in n for n in rc.TACTILE_NODE_NAMES for f in rc.TIP_NAMES) == 32
    bodies = {m.body(int(m.site(n).bodyid[0])).name for n in rc.TACTILE_NODE_NAMES}
    assert {"index_distal", "middle_distal", "ring_distal", "thumb_distal", "palm"} <= bodies
    # LEAP joint ranges (rad).
    np.testing.assert_allclose(m.joint("index_mcp").range, (-0.314, 2.23))
    np.testing.assert_allclose(m.joint("ring_rot").range, (-1.047, 1.047))
    np.testing.assert_allclose(m.joint("middle_pip").range, (-0.506, 1.885))
    np.testing.assert_allclose(m.joint("index_dip").range, (-0.366, 2.042))


def test_xarm6_kinematics_match_xarm_ros():
    # Flange position at q = 0 from the xarm_ros joint origins, composed by hand:
    # j1 z 0.267; j2 roll -pi/2; j3 (0.0535, -0.2845, 0); j4 (0.0775, 0.3425, 0) roll -pi/2;
    # j5 roll +pi/2; j6 (0.076, 0.097, 0) roll -pi/2.
    def rx(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])

    R, p = np.eye(3), np.array([0, 0, 0.267])
    for off, roll in (
        ((0, 0, 0), -np.pi / 2),
        ((0.0535, -0.2845, 0), 0.0),
        ((0.0775, 0.3425, 0), -np.pi / 2),
        ((0, 0, 0), np.pi / 2),
        ((0.076, 0.097, 0), -np.pi / 2),
    ):
        p = p + R @ np.array(off)
        R = R @ rx(roll)
    m = load_model(get_task("pick_place"))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.body("link6").xpos, p, atol=1e-6)
    np.testing.assert_allclose(d.body("link6").xmat.reshape(3, 3), R, atol=1e-6)


def test_xml_is_generated_from_the_script():
    from envs.robot import generate_xml

    assert generate_xml.OUT.read_text() == generate_xml.build()


@pytest.mark.parametrize("task", TASK_NAMES)
def test_success_on_constructed_states(task):
    spec = get_task(task)
    m = load_model(spec)
    q0 = jnp.asarray(home_qpos(m))
    xpos = jnp.zeros((m.nbody, 3))
    if task == "pick_place":
        good = q0.at[22:25].set(jnp.array([0.45, 0.26, 0.025]))
        bad = [
            q0.at[22:25].set(jnp.array([0.45, -0.04, 0.025])),  # still at the start
            q0.at[22:25].set(jnp.array([0.45, 0.26, 0.20])),  # above the bin, not in it
            q0.at[22:25].set(jnp.array([0.45, 0.36, 0.025])),
        ]  # beside the bin
    elif task == "cube_push":
        good = q0.at[22:25].set(jnp.array([0.45, 0.13, 0.025]))
        bad = [
            q0.at[22:25].set(jnp.array([0.45, -0.06, 0.025])),
            q0.at[22:25].set(jnp.array([0.45, 0.08, 0.025])),  # at the entrance only
            q0.at[22:25].set(jnp.array([0.55, 0.13, 0.025])),
        ]
    else:
        good = q0.at[22].set(np.radians(75))
        bad = [q0.at[22].set(0.0), q0.at[22].set(np.radians(45)), q0.at[22].set(-np.radians(90))]
    succ = jax.jit(spec.success)
    assert bool(succ(good, xpos))
    for q in bad:
        assert not bool(succ(q, xpos))


def test_eval_and_demo_ranges_match_the_paper():
    # (evaluation states, demo range size, evaluation range size) from App. A.1.
    sizes = {
        "pick_place": (121, (0.12, 0.12), (0.16, 0.16)),
        "cube_push": (60, (0.02, 0.08), (0.02, 0.16)),
        "rotate_cross": (50, (0.10, 0.10), (0.12, 0.12)),
    }
    for name, (n, demo, evaluation) in sizes.items():
        t = get_task(name)
        assert t.eval_states.shape == (n, 2)
        lo, hi = np.array(t.demo_low), np.array(t.demo_high)
        np.testing.assert_allclose(hi - lo, demo, atol=1e-9)
        centre, half = (lo + hi) / 2, np.array(evaluation) / 2
        assert np.all(np.abs(t.eval_states - centre) <= half + 1e-6)  # inside the eval range
        ood = np.any((t.eval_states < lo - 1e-6) | (t.eval_states > hi + 1e-6), axis=1)
        assert 0 < ood.sum() < n  # both in- and out-of-distribution states
    np.testing.assert_allclose(np.ptp(get_task("pick_place").eval_states, 0), (0.16, 0.16), atol=1e-6)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_batched_reset_step_shapes_and_determinism(task, env_factory):
    env = env_factory(task)
    s = env.batch_reset(jax.random.split(jax.random.PRNGKey(7), 2))
    s_again = env.batch_reset(jax.random.split(jax.random.PRNGKey(7), 2))
    size = env.image_size
    assert s.obs["proprio"].shape == (2, 22)
    assert s.obs["rgb"].shape == (2, 2, size, size, 3) and s.obs["rgb"].dtype == jnp.float32
    assert s.obs["tactile"].shape == (2, 44)
    assert s.obs["saliency"].shape == (2, 2, size, size)
    assert 0.0 <= float(s.obs["rgb"].min()) and float(s.obs["rgb"].max()) <= 1.0
    assert float(s.obs["rgb"].std()) > 0.05  # a real image, not a constant
    np.testing.assert_array_equal(np.asarray(s.init), np.asarray(s_again.init))
    np.testing.assert_array_equal(np.asarray(s.obs["rgb"]), np.asarray(s_again.obs["rgb"]))
    lo, hi = np.array(env.task.demo_low), np.array(env.task.demo_high)
    assert np.all((np.asarray(s.init) >= lo) & (np.asarray(s.init) <= hi))
    action = s.obs["proprio"].at[:, 0].add(0.05)  # turn the base a little
    s1 = env.batch_step(s, action)
    s1_again = env.batch_step(s_again, action)
    np.testing.assert_array_equal(np.asarray(s1.data.qpos), np.asarray(s1_again.data.qpos))
    np.testing.assert_array_equal(np.asarray(s1.obs["rgb"]), np.asarray(s1_again.obs["rgb"]))
    assert np.all(np.asarray(s1.step) == 1)
    assert np.all(np.asarray(s1.data.qpos[:, 0]) > 0.01)  # the arm moved towards the target
    env.check_errors(s1)


def test_occlusion_only_when_asked(pick_env):
    env = pick_env
    init = jnp.asarray(env.task.eval_states[:2])
    normal = env.batch_reset_to(init, jnp.array([False, False]))
    mixed = env.batch_reset_to(init, jnp.array([False, True]))
    rgb_n, rgb_m = np.asarray(normal.obs["rgb"]), np.asarray(mixed.obs["rgb"])
    mask = np.asarray(env.occlusion_mask)  # (2, H, W)
    np.testing.assert_array_equal(rgb_m[0], rgb_n[0])  # world 0 not occluded
    assert np.all(rgb_m[1][mask] == 0.0)  # black inside the rectangle
    np.testing.assert_array_equal(rgb_m[1][~mask], rgb_n[1][~mask])  # untouched outside
    assert rgb_n[1][mask].max() > 0.1
    # Same-size rectangles in every task and camera.
    assert mask[0].sum() == mask[1].sum()
    np.testing.assert_array_equal(np.asarray(normal.obs["saliency"]), np.asarray(mixed.obs["saliency"]))


def test_camera_sees_fiducial_at_its_projected_pixel(pick_env):
    env = pick_env
    s = env.batch_reset_to(jnp.asarray(env.task.eval_states[:2]))
    rgb = np.asarray(s.obs["rgb"][0])  # (2, H, W, 3)
    m = env.mj_model
    point = m.geom("fiducial").pos.astype(np.float32)
    K, R, t = (np.asarray(a, np.float64) for a in env.cameras)
    for c in range(2):
        x = R[c] @ point + t[c]
        u, v = (K[c] @ x)[:2] / x[2]
        img = rgb[c]
        yellow = (img[..., 0] > 0.6) & (img[..., 1] > 0.5) & (img[..., 2] < 0.3)
        assert yellow.sum() >= 2, f"camera {c}: fiducial not visible"
        vs, us = np.nonzero(yellow)
        assert abs(us.mean() - u) < 1.0 and abs(vs.mean() - v) < 1.0, (c, us.mean(), vs.mean(), u, v)


def test_bad_input_is_refused(pick_env):
    env = pick_env
    s = env.batch_reset_to(jnp.asarray(env.task.eval_states[:2]))
    one = jax.tree.map(lambda x: x[0] if x.ndim and x.shape[0] == 2 else x, s)
    with pytest.raises(ValueError, match="shape"):
        env.step(one, jnp.zeros((21,), jnp.float32))
    with pytest.raises(TypeError, match="float"):
        env.step(one, jnp.zeros((22,), jnp.int32))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(one, jnp.full((22,), jnp.nan, jnp.float32))
    # Under jit the NaN world holds its targets, is flagged, and check_errors names it.
    action = s.obs["proprio"].at[1, 3].set(jnp.nan)
    s1 = env.batch_step(s, action)
    assert np.all(np.isfinite(np.asarray(s1.data.qpos)))
    with pytest.raises(RuntimeError, match=r"worlds \[1\] received a non-finite"):
        env.check_errors(s1)
    with pytest.raises(ValueError, match=r"occluded must be one of \(0, 1, 2\).*got 3"):
        env.reset_to(jnp.asarray(env.task.eval_states[0]), 3)
    with pytest.raises(ValueError, match="occluded must be one bool or int"):
        env.reset_to(jnp.asarray(env.task.eval_states[0]), 0.5)
    with pytest.raises(ValueError, match="unknown task 'pick'"):
        make_env("pick", num_worlds=2)
    with pytest.raises(ValueError, match="image_size"):
        make_env("pick_place", num_worlds=2, image_size=8)
    with pytest.raises(ValueError, match="num_worlds"):
        make_env("pick_place", num_worlds=0)
    with pytest.raises(TypeError, match="unknown options"):
        make_env("pick_place", num_worlds=2, imagesize=64)
