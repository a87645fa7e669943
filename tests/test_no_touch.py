"""The "occluded_no_touch" condition's policy input: touch removed (all-zero saliency maps, tactile
readings of 0 N) for the flagged worlds only, before any fusion reads it. Checked per fusion
mechanism (the saliency channel of the RGB-S variants, the tactile vector of concat / FiLM /
cross-attention / CLIP, the RGB overlay drawn from the maps): a policy whose actions depend on
touch acts on a flagged world exactly as on the same world with all-zero touch, and otherwise
not. The closed-loop side (the flag reaching the rollout, the env untouched, the pairing by
sampling noise) is in tests/train/test_evaluate.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.data.augment import AugmentConfig
from rgbs_jax.data.normalizer import fit_normalizer
from rgbs_jax.evaluate import rollout_observation
from rgbs_jax.models.fusion import FUSIONS
from rgbs_jax.observation import policy_obs, without_touch
from rgbs_jax.policy import Policy, tiny_config
from rgbs_jax.train import reads_touch

# RGB-S (the saliency channel) in the default run; the other mechanisms are slow (each fusion's
# policy compiles for 1-2.5 min on the loaded 2-core CPU; all eight passed, NOTES of session 20).
DEFAULT_FUSIONS = ("rgbs",)
TOUCH_FUSIONS = [
    f if f in DEFAULT_FUSIONS else pytest.param(f, marks=pytest.mark.slow) for f in FUSIONS if reads_touch(f)
]


def test_without_touch_zeroes_the_flagged_samples_only():
    k = jax.random.split(jax.random.PRNGKey(0), 2)
    sal = jax.random.uniform(k[0], (3, 2, 2, 8, 8))  # (B, T_o, C, H, W)
    tac = 1.0 + jax.random.uniform(k[1], (3, 2, 44))  # every reading > 0
    remove = jnp.array([False, True, False])
    s2, t2 = without_touch(sal, tac, remove)
    assert float(jnp.max(jnp.abs(s2[1]))) == 0.0 and float(jnp.max(jnp.abs(t2[1]))) == 0.0
    for b in (0, 2):
        np.testing.assert_array_equal(np.asarray(s2[b]), np.asarray(sal[b]))
        np.testing.assert_array_equal(np.asarray(t2[b]), np.asarray(tac[b]))
    with pytest.raises(ValueError, match=r"remove must be \(B,\)"):
        without_touch(sal, tac, jnp.array([True, False]))


def _normalizer(rng):
    data = {
        "proprio": rng.normal(size=(50, 22)),
        "action": rng.normal(size=(50, 22)),
        "tactile": np.abs(rng.normal(size=(50, 44))) * 3,
    }
    return fit_normalizer({k: v.astype(np.float32) for k, v in data.items()}, keys=("proprio", "action", "tactile"))


def _perturbed(variables, seed):
    """Every weight moved by noise: a policy whose actions depend on all of its inputs (RGB-S starts
    with zero saliency weights, which would read no touch by construction)."""
    leaves, tree = jax.tree_util.tree_flatten(variables)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    out = [
        x + 0.2 * jax.random.normal(k, x.shape, x.dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x
        for x, k in zip(leaves, keys)
    ]
    return jax.tree_util.tree_unflatten(tree, out)


@pytest.mark.parametrize("fusion", TOUCH_FUSIONS)
def test_no_touch_input_is_the_all_zero_touch_input_for_every_fusion(fusion):
    """Three worlds with the same RGB and proprio: 0 has touch and the no-touch flag, 1 has all-zero
    touch (no flag), 2 has world 0's touch (no flag). Through the rollout's observation and
    `policy_obs`, world 0's actions equal world 1's and differ from world 2's."""
    pc = tiny_config("bc_mlp", fusion)
    rng = np.random.default_rng(1)
    t_o, size = pc.obs_horizon, pc.fusion.image_size[0]
    rgb = jnp.asarray(np.broadcast_to(rng.uniform(size=(1, 2, size, size, 3)), (3, 2, size, size, 3)), jnp.float32)
    proprio = jnp.asarray(np.broadcast_to(rng.normal(size=(1, 22)), (3, 22)), jnp.float32)
    touch_map = np.zeros((2, size, size), np.float32)
    touch_map[:, 20:36, 24:40] = rng.uniform(0.3, 1.0, (2, 16, 16))  # a contact blob in both cameras
    touch_vec = np.abs(rng.normal(size=44)).astype(np.float32) * 4
    sal = jnp.asarray(np.stack([touch_map, 0 * touch_map, touch_map]))
    tac = jnp.asarray(np.stack([touch_vec, 0 * touch_vec, touch_vec]))
    normalizer = _normalizer(rng)
    step = rollout_observation(
        {"rgb": rgb, "saliency": sal, "proprio": proprio, "tactile": tac},
        normalizer,
        no_touch=jnp.array([True, False, False]),
    )
    hist = {k: jnp.repeat(v[:, None], t_o, axis=1) for k, v in step.items()}
    obs = policy_obs(
        hist["rgb"],
        hist["saliency"],
        hist["proprio"],
        hist["tactile"],
        augment=AugmentConfig(kind="none"),
        fusion=fusion,
        rng=None,
        train=False,
    )
    # what the fusions get: world 0's touch is world 1's, the 0 N reading normalized (not 0)
    np.testing.assert_array_equal(np.asarray(obs["saliency"][0]), np.asarray(obs["saliency"][1]))
    np.testing.assert_array_equal(np.asarray(obs["tactile"][0]), np.asarray(obs["tactile"][1]))
    np.testing.assert_array_equal(np.asarray(obs["rgb"][0]), np.asarray(obs["rgb"][1]))
    assert float(jnp.max(jnp.abs(obs["tactile"][0] - normalizer.normalize("tactile", jnp.zeros(44))))) == 0.0
    if fusion == "rgb_overlay":  # the overlay is drawn where the maps are: not on world 0
        np.testing.assert_array_equal(np.asarray(obs["rgb"][0]), np.asarray(hist["rgb"][0]))
        assert float(jnp.max(jnp.abs(obs["rgb"][2] - hist["rgb"][2]))) > 0.1
    policy = Policy(pc)
    variables = _perturbed(policy.init(jax.random.PRNGKey(0), {k: v[:1] for k, v in obs.items()}), 3)
    act = np.asarray(jax.jit(policy.predict_action_chunk)(variables, obs, jax.random.PRNGKey(5)))
    gap = np.abs(act[2] - act[1]).max()
    print(
        f"{fusion}: |a(touch) - a(zero touch)| = {gap:.3g}, |a(no_touch) - a(zero touch)| = "
        f"{np.abs(act[0] - act[1]).max():.3g}"
    )
    assert gap > 1e-3, f"{fusion}: the test policy must depend on touch"
    np.testing.assert_allclose(act[0], act[1], rtol=0, atol=1e-6 * max(1.0, float(np.abs(act).max())))
