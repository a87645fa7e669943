"""Scripted experts as waypoint programs: a phase machine over palm poses and hand synergies.

A task's expert is a `Script`: a function that builds one episode's `Plan` (P waypoints, each a palm
pose, a hand pose and a duration, with per-episode noise) and an optional retry rule. Acting is the
same for every task:

  phase k, timer t  ->  s = smoothstep((t + 1) / dur[k])
  palm  = pivot + Rz(arc + offset) @ lerp(from_rel, rel[k], s)    (world, m)
  R     = Rz(arc + offset + twist) @ R_home
          arc = lerp(from_arc, arc[k], s), twist = lerp(from_twist, twist[k], s)
  hand  = lerp(from_hand, hand[k], s)                               (16 joint targets, rad)
  arm   = DLS IK of the palm pose, warm-started from the previous command
  action = [arm (6), hand (16)]                                     (22 joint targets, rad)

Interpolating `rel` with `arc` fixed moves the palm on a straight line; interpolating `arc` with
`rel` fixed sweeps it on an arc about the pivot's vertical axis, the palm turning with it
(rotate_cross); `twist` turns the palm about its vertical axis without moving it (cube_push). When phase k ends
the expert moves to k + 1, except at `retry_phase`: if the task's success test fails there, it
jumps back to `retry_to` with a new yaw `offset` read from the state (e.g. the cross's current
angle), which re-targets every later waypoint. The last phase is a hold; `finished` turns True once
it has run its duration.

Touch corrections (the experts that stand in for a teleoperator's contact-rich corrections): a
script with a `correct` rule reads, every step, the 44 tactile node readings and the measured joint
angles (exactly what the policy gets, never the object's pose) and may decide to re-grasp: the
expert then jumps to the script's `reopen_phase` (open the hand where it is), then to the phase
after it (move to the pivot the contact implies), then back to `correct_to` (e.g. the descent), with
the pivot moved to the new estimate and every waypoint marked `absolute` (e.g. the bin) kept where it
was. `ExpertState.correcting` is True from such a decision until the re-grasp is accepted.

Everything is pure JAX on one world (vmap over worlds at the boundary); the expert state is a pytree.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.robot import constants as rc
from rgbs_jax.experts.ik import rot_z, solve_ik
from rgbs_jax.kinematics import KinematicChain, site_pose

# Palm orientation at ARM_HOME: palm x = world +x (palm faces +x), z = world -z (fingers down).
R_HOME = np.diag([1.0, -1.0, -1.0]).astype(np.float32)


def hand_pose(
    index=(0.0, 0.0, 0.0, 0.0), middle=(0.0, 0.0, 0.0, 0.0), ring=(0.0, 0.0, 0.0, 0.0), thumb=(0.0, 0.0, 0.0, 0.0)
) -> np.ndarray:
    """(16,) hand joint targets [rad]: fingers as (mcp, rot, pip, dip), thumb as (cmc, axl, mcp, ipl)."""
    return np.asarray(tuple(index) + tuple(middle) + tuple(ring) + tuple(thumb), np.float32)


@struct.dataclass
class Plan:
    """One episode's waypoints (P phases).

    Attributes:
      pivot: (3,) world point [m] the waypoints are relative to (e.g. the object's initial centre).
      rel: (P, 3) palm position relative to the pivot, in the pivot frame rotated by yaw + offset [m].
      arc: (P,) rotation of `rel` (and of the palm) about the pivot's vertical axis [rad].
      twist: (P,) extra rotation of the palm about world +z [rad] (does not move `rel`).
      hand: (P, 16) hand joint targets [rad].
      dur: (P,) phase durations [control steps] (>= 1).
    """

    pivot: jax.Array
    rel: jax.Array
    arc: jax.Array
    twist: jax.Array
    hand: jax.Array
    dur: jax.Array


@struct.dataclass
class ExpertState:
    """One world's expert state.

    Attributes:
      plan: this episode's `Plan`.
      phase: () int32 current phase; timer: () int32 steps spent in it.
      from_rel (3,), from_arc (), from_twist (), from_hand (16,): the waypoint the current phase
        starts from.
      offset: () yaw offset [rad] added to every waypoint (set by retries).
      q_cmd: (22,) last commanded joint targets [rad] (IK warm start).
      bias: (3,) palm position correction [m] added to the IK target: an integrator of the
        measured palm error (the position-controlled arm sags under gravity by ~1 cm).
      retries: () int32 retries taken; finished: () bool the last phase has run out.
      corrections: () int32 touch corrections taken (see `Script.correct`).
      correcting: () bool the expert is in a touch correction: from the step it decided one until
        the re-grasp is accepted (or corrections run out).
      memory: (Script.memory_size,) what the script's `remember` rule keeps from touch (e.g. the
        palm's yaw at the last finger contact); empty for scripts without one.
    """

    plan: Plan
    phase: jax.Array
    timer: jax.Array
    from_rel: jax.Array
    from_arc: jax.Array
    from_twist: jax.Array
    from_hand: jax.Array
    offset: jax.Array
    q_cmd: jax.Array
    bias: jax.Array
    retries: jax.Array
    finished: jax.Array
    corrections: jax.Array
    correcting: jax.Array
    memory: jax.Array


@dataclasses.dataclass(frozen=True)
class Script:
    """A task's scripted expert.

    Attributes:
      build_plan: (rng, qpos (nq,), init (2,)) -> Plan, pure JAX (draws the episode's noise).
      phase_names: (P,) names, for diagnostics.
      retry_phase: phase after which a failed success test triggers a retry (-1: never).
      retry_to: phase a retry jumps back to.
      retry_offset: qpos -> yaw offset [rad] of the retried waypoints.
      max_retries: retries allowed before the expert goes on to the final phases regardless.
      track: optional (expert, expert_state, qpos) -> pivot (3,): closed-loop correction of the
        pivot from the measured state (e.g. keep the pusher centred on the moving cube).
      bias_limit: cap [m] on each axis of the sag correction (see `ExpertState.bias`); small for
        tasks that press on things (the integrator winds up against a contact).
      next_phase: optional (P,) successor of each phase (default k + 1); lets a script keep phases
        that only a correction enters (e.g. `reopen`) out of the normal sequence.
      correct: optional (expert, expert_state, q (22,), tactile (44,)) -> (decide () bool, new pivot
        (3,)): the touch-correction rule, called every step with the measured joint angles and the
        tactile readings only. It must not read the object's pose.
      accept_phase: phase whose normal end (no correction decided) accepts the grasp and ends a
        correction (`ExpertState.correcting` turns False).
      reopen_phase: phase a correction jumps to (its `rel` is overwritten with the palm's current
        target re-expressed for the new pivot, raised by `reopen_rise`); the phase after it moves
        to the new pivot and then continues at `correct_to`.
      correct_to: phase after `reopen_phase + 1`.
      max_corrections: corrections allowed per episode.
      absolute: optional (P,) bool, waypoints that stay fixed in the world when a correction moves
        the pivot (e.g. the bin).
      reopen_rise: palm rise [m] while reopening.
      memory_size: length of `ExpertState.memory`.
      remember: optional (expert, expert_state, q (22,), tactile (44,)) -> (memory_size,) new
        memory, called every step before `correct` (joint angles and readings only).
      retry_test: optional (expert, expert_state, q (22,), tactile (44,)) -> (retry () bool,
        offset () rad, pivot (3,)): decides at the end of `retry_phase`, from what the policy
        also gets, whether to retry, from which yaw and about which pivot, instead of the task's
        success test on the true state and `retry_offset`. Such a retry counts as a touch
        correction (`corrections`, `correcting` until `accept_phase` next ends) and needs
        corrections left.
    """

    build_plan: Callable
    phase_names: tuple[str, ...]
    retry_phase: int = -1
    retry_to: int = 0
    retry_offset: Callable | None = None
    max_retries: int = 0
    track: Callable | None = None
    bias_limit: float = 0.03
    next_phase: tuple[int, ...] | None = None
    correct: Callable | None = None
    accept_phase: int = -1
    reopen_phase: int = -1
    correct_to: int = 0
    max_corrections: int = 0
    absolute: tuple[bool, ...] | None = None
    reopen_rise: float = 0.02
    memory_size: int = 0
    remember: Callable | None = None
    retry_test: Callable | None = None


def jitter_durations(rng, dur, low=0.85, high=1.2) -> jax.Array:
    """(P,) durations [steps] scaled by independent U(low, high) factors, rounded, >= 1."""
    dur = jnp.asarray(dur, jnp.float32)
    scale = jax.random.uniform(rng, dur.shape, minval=low, maxval=high)
    return jnp.maximum(1, jnp.round(dur * scale)).astype(jnp.int32)


class ScriptedExpert:
    """Binds a `Script` to an env: `init(rng, env_state)` and `act(expert_state, env_state)`.

    Both are pure one-world functions (vmap them over worlds; jit at the boundary).
    """

    def __init__(
        self, env, script: Script, *, ik_iters: int = 3, bias_gain: float = 0.3, bias_limit: float | None = None
    ):
        self.env = env
        self.script = script
        self.chain = KinematicChain.from_mujoco(env.mj_model)
        self.ik_iters = ik_iters
        self.bias_gain = bias_gain
        self.bias_limit = script.bias_limit if bias_limit is None else bias_limit
        self.success_fn = env.task.success
        jr = np.asarray(env.mj_model.jnt_range[: rc.NUM_JOINTS], np.float32)
        self.joint_low, self.joint_high = jnp.asarray(jr[:, 0]), jnp.asarray(jr[:, 1])
        self.q_home = jnp.asarray(np.asarray(rc.ARM_HOME + rc.HAND_HOME, np.float32))
        self.palm_home = np.asarray(site_pose(self.chain, self.q_home, rc.PALM_SITE)[0])

    @property
    def num_phases(self) -> int:
        return len(self.script.phase_names)

    def init(self, rng: jax.Array, env_state) -> ExpertState:
        """Expert state for a freshly reset world (one world)."""
        qpos = env_state.data.qpos
        return self.init_from(rng, qpos, env_state.init)

    def init_from(self, rng, qpos, init) -> ExpertState:
        """`init` on raw arrays: qpos (nq,) and the object's initial (x, y)."""
        plan = self.script.build_plan(rng, qpos, init)
        if plan.rel.shape != (self.num_phases, 3):
            raise ValueError(f"plan.rel must be ({self.num_phases}, 3), got {plan.rel.shape}")
        q_cmd = jnp.asarray(qpos[: rc.NUM_JOINTS], jnp.float32)
        zero = jnp.zeros((), jnp.int32)
        return ExpertState(
            plan=plan,
            phase=zero,
            timer=zero,
            from_rel=jnp.asarray(self.palm_home, jnp.float32) - plan.pivot,
            from_arc=jnp.zeros((), jnp.float32),
            from_twist=jnp.zeros((), jnp.float32),
            from_hand=q_cmd[rc.NUM_ARM_JOINTS :],
            offset=jnp.zeros((), jnp.float32),
            q_cmd=q_cmd,
            bias=jnp.zeros(3, jnp.float32),
            retries=zero,
            finished=jnp.zeros((), bool),
            corrections=zero,
            correcting=jnp.zeros((), bool),
            memory=jnp.zeros((self.script.memory_size,), jnp.float32),
        )

    def interpolated(self, es: ExpertState):
        """(rel (3,), arc (), twist (), hand (16,)) of the current step, before the pivot frame."""
        p, k = es.plan, es.phase
        s = jnp.clip((es.timer + 1).astype(jnp.float32) / p.dur[k].astype(jnp.float32), 0.0, 1.0)
        s = s * s * (3.0 - 2.0 * s)
        rel = es.from_rel + s * (p.rel[k] - es.from_rel)
        arc = es.from_arc + s * (p.arc[k] - es.from_arc)
        twist = es.from_twist + s * (p.twist[k] - es.from_twist)
        hand = es.from_hand + s * (p.hand[k] - es.from_hand)
        return rel, arc, twist, hand

    def targets(self, es: ExpertState):
        """Palm target (pos (3,), rot (3, 3)) and hand targets (16,) of the current step."""
        p = es.plan
        rel, arc, twist, hand = self.interpolated(es)
        r = rot_z(arc + es.offset)
        return p.pivot + r @ rel, rot_z(arc + es.offset + twist) @ jnp.asarray(R_HOME), hand

    @property
    def reads_touch(self) -> bool:
        """Whether this expert's actions depend on the tactile readings."""
        sc = self.script
        return sc.correct is not None or sc.remember is not None or sc.retry_test is not None

    def act(self, es: ExpertState, env_state) -> tuple[ExpertState, jax.Array]:
        """One control step: (new expert state, (22,) joint targets [rad]). A touch-correcting
        expert reads the observation's tactile readings (`env_state.obs["tactile"]`)."""
        return self.act_from(es, env_state.data.qpos, env_state.obs["tactile"])

    def act_from(self, es: ExpertState, qpos, tactile=None) -> tuple[ExpertState, jax.Array]:
        """`act` on the raw qpos (nq,) and tactile readings (44,) (used by tests and MuJoCo C).

        A touch-correcting script needs `tactile`; its correction reads only qpos[:22] (the joint
        angles) and `tactile`."""
        sc = self.script
        if self.reads_touch:
            if tactile is None:
                raise ValueError(
                    "this expert corrects from touch: act_from needs the (44,) tactile readings, got tactile=None"
                )
            q = jnp.asarray(qpos[: rc.NUM_JOINTS], jnp.float32)
            tactile = jnp.asarray(tactile, jnp.float32)
            if sc.remember is not None:
                es = es.replace(memory=sc.remember(self, es, q, tactile).astype(jnp.float32))
            if sc.correct is not None:
                es = self._maybe_correct(es, q, tactile)
        if self.script.track is not None:
            es = es.replace(plan=es.plan.replace(pivot=self.script.track(self, es, qpos)))
        pos, rot, hand = self.targets(es)
        # Integral correction of the arm's steady-state sag: the measured palm (FK of the joint
        # readings) against the target of the previous step, which it was commanded to reach.
        prev_pos, _, _ = self.targets(es.replace(timer=jnp.maximum(es.timer - 1, 0)))
        palm = site_pose(self.chain, qpos[: rc.NUM_JOINTS].astype(jnp.float32), rc.PALM_SITE)[0]
        bias = jnp.clip(es.bias + self.bias_gain * (prev_pos - palm), -self.bias_limit, self.bias_limit)
        q = solve_ik(
            self.chain,
            es.q_cmd,
            pos + bias,
            rot,
            iters=self.ik_iters,
            joint_low=self.joint_low,
            joint_high=self.joint_high,
        )
        action = jnp.concatenate([q[: rc.NUM_ARM_JOINTS], hand])
        return self._advance(es, qpos, tactile).replace(q_cmd=action, bias=bias), action

    def _maybe_correct(self, es: ExpertState, q, tactile) -> ExpertState:
        """Applies the script's touch-correction rule: on a decision, jump to `reopen_phase` with the
        pivot moved to the new estimate (the palm's current target kept, absolute waypoints kept)."""
        sc = self.script
        decide, new_pivot = sc.correct(self, es, jnp.asarray(q, jnp.float32), jnp.asarray(tactile, jnp.float32))
        decide = decide & (es.corrections < sc.max_corrections)
        p = es.plan
        pos, _, hand = self.targets(es)
        _, arc, twist, _ = self.interpolated(es)
        yaw = arc + es.offset
        here = rot_z(-yaw) @ (pos - new_pivot) + jnp.asarray([0.0, 0.0, sc.reopen_rise])
        delta = rot_z(-yaw) @ (p.pivot - new_pivot)
        absolute = jnp.zeros(self.num_phases, bool) if sc.absolute is None else jnp.asarray(sc.absolute)
        rel = jnp.where(absolute[:, None], p.rel + delta, p.rel).at[sc.reopen_phase].set(here)
        moved = p.replace(pivot=new_pivot.astype(jnp.float32), rel=rel)
        corrected = es.replace(
            plan=moved,
            phase=jnp.asarray(sc.reopen_phase, jnp.int32),
            timer=jnp.zeros((), jnp.int32),
            from_rel=rot_z(-yaw) @ (pos - new_pivot),
            from_arc=arc,
            from_twist=twist,
            from_hand=hand,
            corrections=es.corrections + 1,
            correcting=jnp.ones((), bool),
        )
        return jax.tree_util.tree_map(lambda a, b: jnp.where(decide, a, b), corrected, es)

    def _advance(self, es: ExpertState, qpos, tactile=None) -> ExpertState:
        sc, p, k = self.script, es.plan, es.phase
        last = self.num_phases - 1
        ends = es.timer + 1 >= p.dur[k]
        moving = ends & (k < last)
        succ = k + 1 if sc.next_phase is None else jnp.asarray(sc.next_phase, jnp.int32)[k]
        if sc.correct is not None:
            succ = jnp.where(k == sc.reopen_phase + 1, sc.correct_to, succ)
        at_retry = moving & (k == sc.retry_phase) & (es.retries < sc.max_retries)
        new_offset, pivot = es.offset, p.pivot
        touch_retry = jnp.zeros((), bool)
        if sc.retry_test is not None:  # decided from touch and the joint angles only
            failed, offset, new_pivot = sc.retry_test(
                self, es, jnp.asarray(qpos[: rc.NUM_JOINTS], jnp.float32), tactile
            )
            retry = at_retry & failed & (es.corrections < sc.max_corrections)
            new_offset = jnp.where(retry, offset, es.offset)
            pivot = jnp.where(retry, new_pivot.astype(jnp.float32), p.pivot)
            touch_retry = retry
        else:
            retry = at_retry & ~self.success_fn(qpos, None)
            if sc.retry_offset is not None:
                new_offset = jnp.where(retry, sc.retry_offset(qpos), es.offset)
        nxt = jnp.where(retry, sc.retry_to, succ)
        # The next phase starts where this one ended, re-expressed for the new yaw offset (and
        # pivot: a touch retry may move it).
        from_arc = p.arc[k] + es.offset - new_offset
        end_rel = p.rel[k] + rot_z(-(p.arc[k] + es.offset)) @ (p.pivot - pivot)
        return es.replace(
            plan=p.replace(pivot=pivot),
            phase=jnp.where(moving, nxt, k).astype(jnp.int32),
            timer=jnp.where(moving, 0, es.timer + 1).astype(jnp.int32),
            from_rel=jnp.where(moving, end_rel, es.from_rel),
            from_arc=jnp.where(moving, from_arc, es.from_arc),
            from_twist=jnp.where(moving, p.twist[k], es.from_twist),
            from_hand=jnp.where(moving, p.hand[k], es.from_hand),
            offset=new_offset.astype(jnp.float32),
            retries=(es.retries + retry).astype(jnp.int32),
            finished=es.finished | (ends & (k == last)),
            corrections=(es.corrections + touch_retry).astype(jnp.int32),
            correcting=(es.correcting & ~(ends & (k == sc.accept_phase))) | touch_retry,
        )
