"""`DiffusionConfig.sampler_unroll` changes how the sampling loop is compiled, not its result."""

import dataclasses

import jax
import numpy as np
import pytest

from rgbs_jax.models import fusion as F
from rgbs_jax.policy import Policy, tiny_config


@pytest.mark.parametrize("sampler,steps,unroll", [("ddim", 4, 4), ("ddpm", 6, 3)])
def test_unrolled_loop_gives_the_same_actions(sampler, steps, unroll):
    pc = tiny_config("dp", "rgbs").with_sampler(sampler, steps)
    obs = F.example_obs(pc.fusion, batch=2, obs_steps=pc.obs_horizon)
    v = Policy(pc).init(jax.random.PRNGKey(0), obs)
    key = jax.random.PRNGKey(1)
    a = jax.jit(Policy(pc).predict_action_chunk)(v, obs, key)
    pu = pc.replace(head_config=dataclasses.replace(pc.head_config, sampler_unroll=unroll))
    b = jax.jit(Policy(pu).predict_action_chunk)(v, obs, key)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)  # XLA fuses the unrolled steps differently: float rounding only


def test_sampler_unroll_is_validated():
    hc = tiny_config("dp", "rgbs").head_config
    with pytest.raises(ValueError, match="sampler_unroll"):
        dataclasses.replace(hc, sampler_unroll=0)
