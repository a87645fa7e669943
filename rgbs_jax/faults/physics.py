"""Physics faults in a batch of 4 worlds (see the package docstring), on both physics backends.

Every trial runs the same jitted rollout (`rgbs_jax.sim.rollout`) twice, clean and with one fault
in one world, and checks that the faulty world is flagged (`EnvState.error` bits,
`EnvState.solver_limited`, `Env.check_errors` naming the world) while the other worlds' states are
bit-identical to the clean run's. The trials run with MuJoCo Warp (`physics="warp"`, names as
before) and with MuJoCo C (`physics="mujoco"`, names ending in "[MuJoCo C]"); the overflow trial
differs: Warp's fixed contact buffer against MuJoCo C's MjData arena (no buffer: a too-small arena
is what drops constraints there).
"""

from __future__ import annotations

import random
import re
import time

import numpy as np

from rgbs_jax.faults import GroupResult, Outcome

WORLDS = 4
STEPS = 6


def _run(env, init, fault_world=None, fault=None, steps=STEPS, swing_world=None):
    """(final state, per-step qpos (T, W, nq)) of a rollout; `fault` in "action", "state"."""
    import jax
    import jax.numpy as jnp

    from rgbs_jax.sim import rollout

    def policy(s, t):
        a = s.obs["proprio"]
        if swing_world is not None:  # swing one arm down into the table and cube: many contacts
            a = a.at[swing_world, 1].add(0.3 * (t + 1)).at[swing_world, 2].add(0.3 * (t + 1))
        if fault == "action":
            a = a.at[fault_world, 3].set(jnp.where(t == 2, jnp.nan, a[fault_world, 3]))
        return a

    go = jax.jit(lambda st, n: rollout(env, st, policy, n, record=lambda x: x.data.qpos), static_argnums=1)
    s = env.batch_reset_to(init)
    s, q1 = go(s, 2)
    if fault == "state":
        s = s.replace(data=s.data.replace(qvel=s.data.qvel.at[fault_world, 0].set(jnp.nan)))
    s, q2 = go(s, steps - 2)
    return jax.device_get(s), np.concatenate([np.asarray(q1), np.asarray(q2)])


def _others_equal(qa, qb, world) -> bool:
    keep = [w for w in range(qa.shape[1]) if w != world]
    return qa[:, keep].tobytes() == qb[:, keep].tobytes()


def _named(env, s, worlds) -> tuple[bool, str]:
    try:
        env.check_errors(s)
    except RuntimeError as e:
        got = [int(x) for m in re.findall(r"worlds \[([\d, ]+)\]", str(e)) for x in m.split(",")]
        return sorted(set(got)) == sorted(worlds), str(e)[:200]
    return not worlds, "no error raised"


def physics_faults(ws=None, rng: random.Random | None = None) -> GroupResult:
    t0 = time.perf_counter()
    outcomes = _backend_faults("warp") + _backend_faults("mujoco")
    return GroupResult(
        "physics",
        "physics faults in a batch of worlds (MuJoCo Warp and MuJoCo C)",
        outcomes,
        lost=(
            "nothing: faulty worlds flagged and named, the other worlds' states unchanged"
            if all(o.ok for o in outcomes)
            else "see the failed trials: " + "; ".join(o.case for o in outcomes if not o.ok)
        ),
        checked=f"NaN action, NaN state, solver limit, contact-buffer / arena overflow in {WORLDS} worlds x "
        f"{STEPS} steps against a clean run, on both backends",
        seconds=time.perf_counter() - t0,
    )


def _backend_faults(physics: str) -> list:
    import functools

    import jax.numpy as jnp
    import mujoco

    from rgbs_jax.sim import cphysics
    from rgbs_jax.sim import env as env_lib
    from rgbs_jax.sim import make_env as _make_env

    make_env = functools.partial(_make_env, physics=physics)
    tag = "" if physics == "warp" else " [MuJoCo C]"
    outcomes = []
    env = make_env("pick_place", num_worlds=WORLDS, image_size=16, render=False, tactile=False)
    init = jnp.asarray(env.task.eval_states[:WORLDS])
    clean, q_clean = _run(env, init)
    err = np.asarray(clean.error)
    outcomes.append(Outcome("clean batch" + tag, not err.any(), f"error bits {err.tolist()}"))
    for fault, world, bit in (
        ("action", 0, env_lib.ERROR_NONFINITE_ACTION),
        ("state", 1, env_lib.ERROR_NONFINITE_STATE),
    ):
        s, q = _run(env, init, world, fault)
        e = np.asarray(s.error)
        flagged = [int(w) for w in np.flatnonzero(e)]
        named, msg = _named(env, s, [world])
        others = _others_equal(q, q_clean, world)
        ok = flagged == [world] and bool(e[world] & bit) and named and others
        outcomes.append(
            Outcome(
                f"NaN {fault} in world {world} of {WORLDS}{tag}",
                ok,
                f"flagged worlds {flagged} (bits {e.tolist()}); other worlds "
                f"{'bit-identical to' if others else 'DIFFER from'} the clean run; {msg}",
            )
        )
    # solver-limited steps: one iteration, reported per world, not an error
    lim = make_env("pick_place", num_worlds=WORLDS, image_size=16, render=False, tactile=False, solver_iterations=1)
    s, q = _run(lim, init, swing_world=0)
    limited = np.asarray(s.solver_limited)
    ok = limited.any() and not np.asarray(s.error).any() and np.isfinite(q).all()
    outcomes.append(
        Outcome(
            "solver iteration limit (1 iteration)" + tag,
            bool(ok),
            f"solver_limited per world {limited.tolist()}, errors {np.asarray(s.error).tolist()}",
        )
    )
    if physics == "mujoco":
        # MuJoCo C allocates contacts and constraint rows in the MjData arena; 6000 bytes hold the
        # resting cube's 4 contacts but not their constraint rows, in every world.
        spec = mujoco.MjSpec.from_file(str(env.task.xml))
        spec.memory = 6000
        small_model = spec.compile()
        small_model.opt.timestep = env.mj_model.opt.timestep
        small = make_env("pick_place", num_worlds=WORLDS, image_size=16, render=False, tactile=False)
        small.cphysics = cphysics.CPhysics(small_model)
        s, q = _run(small, init, swing_world=0, steps=10)
        e = np.asarray(s.error)
        flagged = [int(w) for w in np.flatnonzero(e & env_lib.ERROR_PHYSICS_OVERFLOW)]
        named, msg = _named(small, s, flagged)
        ok = flagged == list(range(WORLDS)) and named and "arena" in msg
        outcomes.append(
            Outcome(
                f"MjData arena of 6000 bytes, world 0 swinging{tag}", ok, f"overflow flagged in worlds {flagged}; {msg}"
            )
        )
        return outcomes
    # contact-buffer overflow. MuJoCo Warp pools the contact buffer of all worlds of a shard
    # (naconmax = contacts_per_world x worlds): with 1 per world every world is over its share (the
    # resting cube alone makes 4 contacts); with 4 or 6, world 0 swings into the table while the
    # other three rest within their share, which must then be unaffected.
    big = make_env("pick_place", num_worlds=WORLDS, image_size=16, render=False, tactile=False, contacts_per_world=64)
    _, q_ok = _run(big, init, swing_world=0, steps=10)
    for per_world in (1, 4, 6):
        small = make_env(
            "pick_place", num_worlds=WORLDS, image_size=16, render=False, tactile=False, contacts_per_world=per_world
        )
        s, q = _run(small, init, swing_world=0, steps=10)
        e = np.asarray(s.error)
        flagged = [int(w) for w in np.flatnonzero(e & env_lib.ERROR_PHYSICS_OVERFLOW)]
        named, msg = _named(small, s, flagged)
        equal = [w for w in range(WORLDS) if q[:, w].tobytes() == q_ok[:, w].tobytes()]
        if per_world == 1:
            ok = flagged == list(range(WORLDS)) and named
        else:
            ok = 0 in flagged and named and equal == [1, 2, 3]
        outcomes.append(
            Outcome(
                f"contact buffer {per_world} per world, world 0 swinging{tag}",
                ok,
                f"overflow flagged in worlds {flagged}; worlds equal to a run with a large buffer: {equal}; {msg}",
            )
        )
    return outcomes
