"""Batched expert rollouts: reset from per-episode seeds, then a scan over time of the vmapped
(expert act + env step), compiled once per (env, number of steps, recorder).

Episode seed s determines the whole episode: `jax.random.PRNGKey(s)` splits into the env's reset
key (the object's initial state) and the expert's key (its timing and waypoint noise), so an
episode can be replayed or resumed from its seed alone, whatever batch it ran in.
"""

from __future__ import annotations

import functools
import weakref
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax.experts.registry import get_expert


def episode_keys(seed) -> tuple[jax.Array, jax.Array]:
    """(env reset key, expert key) of episode `seed` (an int or traced int32 scalar)."""
    k_env, k_expert = jax.random.split(jax.random.PRNGKey(seed))
    return k_env, k_expert


def step_summary(state, es, action):
    """Default per-step record: what evaluation needs (cheap)."""
    del action
    return {
        "phase": es.phase,
        "retries": es.retries,
        "finished": es.finished,
        "success": state.success,
        "correcting": es.correcting,
        "corrections": es.corrections,
    }


class ExpertRunner:
    """Runs the task's expert in `env.config.num_worlds` worlds at once.

    Args:
      env: a `rgbs_jax.sim.Env`.
      expert: a `ScriptedExpert` (default: the task's, `get_expert(env)`).
    """

    def __init__(self, env, expert=None):
        self.env = env
        self.expert = expert if expert is not None else get_expert(env)
        self._compiled: dict = {}

    def reset(self, seeds):
        """Batched (env state, expert state) for `seeds` (num_worlds,) int."""
        return self._reset(jnp.asarray(seeds, jnp.int32))

    @functools.cached_property
    def _reset(self):
        def one(seed):
            k_env, k_expert = episode_keys(seed)
            state = self.env.reset(k_env)
            return state, self.expert.init(k_expert, state)

        return jax.jit(jax.vmap(one))

    def run(self, seeds, num_steps: int, record: Callable = step_summary):
        """Rolls out `num_steps` control steps from the episodes `seeds`.

        Args:
          seeds: (num_worlds,) int episode seeds.
          num_steps: control steps (20 Hz).
          record: (batched env state BEFORE the step, batched expert state after acting, batched
            actions (W, 22)) -> pytree recorded per step; plus `next_success` (W,) of the state
            after the step is always recorded.

        Returns:
          (initial env state, final env state, final expert state, records with leading axes
          (num_steps, num_worlds, ...)).
        """
        seeds = np.asarray(seeds)
        if seeds.shape != (self.env.config.num_worlds,):
            raise ValueError(f"seeds must have shape ({self.env.config.num_worlds},) = num_worlds, got {seeds.shape}")
        if isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps < 1:
            raise ValueError(f"num_steps must be a positive int, got {num_steps!r}")
        state0, es0 = self.reset(seeds)
        key = (num_steps, record)
        if key not in self._compiled:
            self._compiled[key] = jax.jit(functools.partial(self._scan, num_steps=num_steps, record=record))
        final, es, recs = self._compiled[key](state0, es0)
        return state0, final, es, recs

    def _scan(self, state, es, *, num_steps, record):
        vact = jax.vmap(self.expert.act)
        vstep = jax.vmap(self.env.step)

        def body(carry, _):
            s, e = carry
            e, a = vact(e, s)
            rec = record(s, e, a)
            s = vstep(s, a)
            rec = dict(rec, next_success=s.success)
            return (s, e), rec

        (state, es), recs = jax.lax.scan(body, (state, es), None, length=num_steps)
        return state, es, recs


_RUNNERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def runner_for(env, expert: str = "perfect", **options) -> ExpertRunner:
    """The env's shared `ExpertRunner` of the `expert` kind ("touch" | "perfect"; options:
    `get_expert`'s noise_share, blind); its compiled rollouts are reused across calls."""
    per_env = _RUNNERS.setdefault(env, {})
    key = (expert, tuple(sorted(options.items())))
    if key not in per_env:
        expert_obj = get_expert(env, expert, **options)
        if expert_obj.reads_touch and env.tactile is None:
            raise ValueError(
                f"the {expert!r} expert of {env.config.task} corrects from touch: "
                f"it needs an env with touch (make_env(..., tactile=True))"
            )
        per_env[key] = ExpertRunner(env, expert_obj)
    return per_env[key]
