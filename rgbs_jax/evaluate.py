"""`python -m rgbs_jax.evaluate`: batched closed-loop evaluation, normal and occluded (paper Table 1).

    python -m rgbs_jax.evaluate --run runs/pick_place_dp_rgbs [runs/<seed 2> ...] [--episodes N] [--worlds W]
        [--states all|demo_range|outer_ring] [--steps T]
        [--conditions normal occluded occluded_after_touch occluded_no_touch] [--random-shift PX]
        [--saliency-mode force|binary] [--shift DX DY] [--sampler ddpm|ddim] [--inference-steps K]
        [--checkpoint STEP | --which best] [--devices N] [--out DIR]

One compiled `lax.scan` over time runs, for W worlds at once (`jax.vmap` of the env's one-world
step inside the scan: scan-of-vmap), physics, touch, rendering, saliency, the occlusion mask (per
world: normal and occluded episodes share one rollout) and policy inference. The carry holds the
env state, the last T_o observations (at t = 0 the first observation repeated, as diffusion_policy's
wrappers do) and the action queue: every `n_action_steps` steps (the same step for all worlds, so
`lax.cond` really skips the policy in between) a chunk is predicted and then executed open-loop.

The episodes are the task's evaluation initial states (121 / 60 / 50) times the conditions:
"normal", "occluded" (the occlusion rectangles black in both cameras from the first frame, the
paper's simulation protocol) and, on request, "occluded_after_touch" (black from the first frame in
which a tactile node reads a force: the paper's real-world "mask after the interaction stage") and
"occluded_no_touch" (occluded from the first frame, and the policy's input without touch: all-zero
saliency maps and zero tactile readings in every frame it observes, `observation.without_touch`,
so that every fusion, the RGB overlay included, sees no contact; the physics, the env state and
the recorded frames and contacts are those of "occluded").

Pairing: the episodes of one state share their sampling noise in every condition, and for every
policy (each world draws its DP noise from a key of the evaluation seed and the state's index,
`make_rollout`'s noise_id), so "occluded" and "occluded_no_touch" of a state differ by touch
alone, and two conditions or two policies evaluated with one seed on the same states are paired
per state. Every pair of conditions that ran is compared by McNemar's exact test on the states
(`stats.mcnemar_test`), printed and written to results.json ("paired_tests").
`--states` (`eval.states`) picks a set of them (`envs.tasks.base.select_eval_states`): "all",
"demo_range" (those inside the task's demonstration rectangle; pick_place: the inner 7 x 7 = 49 of
its 11 x 11 grid) or "outer_ring" (the others, 72). `--episodes N` takes N of the set: for "all"
the first N, for the other two N spread over the set (a fixed seeded permutation, first N, sorted).
Every episode records whether its state lies in the demonstration range, and the rates are also
given per region (`success_by_region`). Success is the task's test at any step of the episode
(`EnvState.ever_success`).

The episodes run in batches of `--worlds` worlds (the last batch padded with repeats that are not
counted). The rollout is compiled once ahead of time (`compile_s`), then every batch's run is timed
(`run_s`, their sum; `env_steps_per_s` = world-steps of all batches / run_s); nothing runs twice.

Outputs in `<run>/eval/` (`<run>/eval_<conditions>/` for conditions other than the run's own,
or `--out`): `results.json` (rates per condition and per region,
compile and run times, per-episode results), `results.md` (a Table-1-style row plus the demo-range
and outer-ring rates), `success.png` (bars with 95 % Wilson whiskers, matplotlib) and
`videos/<condition>_<i>.mp4` (H.264: both cameras side by side, the saliency overlaid in a colour
map, a caption with the condition, the step and whether the episode has succeeded so far;
`video.episode_frames`). While it runs, `results.partial.json` holds the
episodes finished so far (rewritten atomically after every batch, removed once `results.json` is
written), so a killed evaluation leaves them on disk.

Devices: the worlds are sharded over all local GPUs (`--devices N` takes the first N; one
device, or a machine without GPUs: unsharded). Each device runs the whole rollout on its
`worlds / N` worlds inside a `jax.shard_map` (the env's `SHARD_AXIS`): XLA's SPMD partitioner cannot split MuJoCo Warp's FFI
calls, so each device simulates, renders and runs the policy on its own shard, and only the
per-episode results are gathered. `--worlds` is rounded up to a multiple of N. A world's sampling
noise depends on its state only (above), not on its shard or batch, so the episodes on 1 and N
devices differ only by floating-point rounding.

Several policies at once: `--run A B C` (`evaluate_runs`, `Evaluator`) evaluates the
seeds of one config (same task, data, saliency, evaluation settings, architecture and
normalizer, e.g. the run directories of `python -m rgbs_jax.train --seeds ...`) in one compiled
rollout of K times the worlds: each shard's worlds are K groups, and the K policies' chunks come
from one `jax.vmap` over their stacked weights. Every run gets its own outputs, as if evaluated
alone (with the same per-state noise as alone).

Ablations at evaluation: `--saliency-mode binary` (Binary RGB-S, Table 3) and `--shift DX DY`
(one fixed misalignment for every episode) re-render the env's saliency; `--random-shift PX`
(Table 4: "fixed within each trial and randomly sampled across trials") shifts each episode's maps
by PX pixels in a direction of its own (`episode_shift`) before the policy sees them, in every
condition asked for (`--random-shift PX --conditions occluded`: the shift under occlusion, written
to eval_random_shift<PX>px_occluded/, each episode recording its condition and "shift"); the RGB-overlay variant is the
`rgb_overlay` fusion (trained so; the overlay is drawn on the fly in training and evaluation) and
the fusion ablations are separate training runs (`train/`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import provenance
from rgbs_jax.config import CONDITION_COLORS, CONDITION_LABELS, CONDITIONS, EVAL_STATES
from rgbs_jax.inference import InferenceSettings
from rgbs_jax.sim.env import OCCLUDE_AFTER_TOUCH, OCCLUDE_FROM_START, OCCLUDE_NEVER, SHARD_AXIS

PARTIAL_NAME = "results.partial.json"  # episodes finished so far, while an evaluation runs
REGIONS = ("demo_range", "outer_ring")
# Each condition's occlusion code for `Env.reset_to` (`rgbs_jax.sim.env.OCCLUDE_*`), and the
# conditions whose policy input has no touch (`make_rollout`'s no_touch; the env is unchanged).
OCCLUSION_OF = {
    "normal": OCCLUDE_NEVER,
    "occluded": OCCLUDE_FROM_START,
    "occluded_after_touch": OCCLUDE_AFTER_TOUCH,
    "occluded_no_touch": OCCLUDE_FROM_START,
}
NO_TOUCH_CONDITIONS = ("occluded_no_touch",)

FUSION_LABELS = {
    "vision": "Vision-Only",
    "concat": "Concat",
    "film": "FiLM",
    "clip": "CLiP",
    "cross_attn": "Cross-Attn",
    "rgbs": "Ours (RGB-S)",
    "rgbs_late": "RGB-S late",
    "rgbs_mid": "RGB-S mid",
    "rgb_overlay": "RGB Overlay",
}


@dataclasses.dataclass
class EvalResult:
    """Results of `evaluate_policy`.

    Attributes:
      success: {condition: rate in [0, 1]}.
      episodes: per-episode dicts {"condition", "index" (into the task's eval_states), "init"
        [x, y], "in_demo_range", "success", "error", "solver_limited", "shift" [dx, dy] (Table 4's
        saliency shift, [0, 0] without one), "no_touch" (touch removed from the policy's input)} ("error":
        `rgbs_jax.sim.env` ERROR_* bits, such episodes count as failures; "solver_limited": a
        physics step reached the solver's iteration limit, noted only).
      frames: {condition: (n_videos, F, C, H, W, 3) uint8 rgb, (n_videos, F, C, H, W) uint8
        saliency} of the first episodes of each condition (empty if videos == 0).
      frame_success: {condition: (n_videos, F) bool}: whether the recorded episode had succeeded
        by each frame (`EnvState.ever_success`), for the videos' captions.
      video_every: control steps between two recorded frames (frame f shows step (f + 1) x this).
      first_obs: raw observations at reset of the first batch {"rgb", "saliency", "proprio",
        "tactile"} (W, ...), "occlusion" (W,) each world's `OCCLUDE_*` code, "occluded" (W,)
        whether its first frame is blacked out and "no_touch" (W,) whether its policy input has no
        touch, for checks.
      env_steps_per_s: world-steps per second of the rollouts (all batches, after compilation).
      num_steps: control steps per episode.
      success_by_region: {condition: {"demo_range": rate, "outer_ring": rate}}, a rate None
        where no episode of that region ran.
      compile_s: seconds to compile the rollout (0 when the `Evaluator` had it compiled).
      run_s: seconds the batches ran (sum over batches, compilation excluded).
      states: the set of evaluation states ("all" | "demo_range" | "outer_ring").
    """

    success: dict
    episodes: list
    frames: dict
    first_obs: dict
    env_steps_per_s: float
    num_steps: int
    success_by_region: dict = dataclasses.field(default_factory=dict)
    compile_s: float = 0.0
    run_s: float = 0.0
    states: str = "all"
    frame_success: dict = dataclasses.field(default_factory=dict)
    video_every: int = 1


def rollout_observation(obs: dict, normalizer, shift=None, no_touch=None) -> dict:
    """One step's observation of W worlds as the rollout keeps it for the policy (`policy_obs`
    then crops it): the env's obs {"rgb", "saliency", "proprio", "tactile"} (W, ...) with each
    world's saliency maps shifted by shift[w] = (dx, dy) px (None: no shift), the touch of the
    worlds where no_touch[w] removed (`observation.without_touch`: zero maps, tactile readings of
    0 N; None: none removed), and proprio and tactile normalized."""
    from rgbs_jax.observation import without_touch
    from rgbs_jax.saliency import shift_saliency

    sal, tactile = obs["saliency"], obs["tactile"]
    if shift is not None:  # (W, C, H, W) maps, one (dx, dy) per world
        sal = jax.vmap(lambda m, d: shift_saliency(m, d[0], d[1]))(sal, shift)
    if no_touch is not None:  # the raw readings: a removed one normalizes as 0 N does
        sal, tactile = without_touch(sal, tactile, no_touch)
    return {
        "rgb": obs["rgb"],
        "saliency": sal,
        "proprio": normalizer.normalize("proprio", obs["proprio"]),
        "tactile": normalizer.normalize("tactile", tactile),
    }


def node_saliency_maps(env):
    """obs {"proprio" (W, 22), "tactile" (W, 44)} -> (W, C, H, W) saliency of the 44 tactile nodes
    placed by forward kinematics (`observation.node_saliency`; readings clipped at 0, as
    `data.lerobot.node_contacts` stores them for training) in the env's cameras, with the env's
    saliency config and image size: what a `data.saliency_source = "nodes"` policy is trained on."""
    from rgbs_jax.kinematics import KinematicChain
    from rgbs_jax.observation import node_saliency

    chain = KinematicChain.from_mujoco(env.mj_model)
    config, cameras, size = env.tactile.saliency_config, env.cameras, env.image_size

    def maps(obs):
        return node_saliency(chain, obs["proprio"], jnp.maximum(obs["tactile"], 0.0), cameras, config, size)

    return maps


def make_rollout(
    env,
    policy,
    cfg,
    normalizer,
    num_steps: int,
    record_worlds: Sequence[int] = (),
    video_every: int = 1,
    policies: int = 1,
    per_episode_shift: bool = False,
):
    """The rollout (variables, init (W, 2), occluded (W,) bool or `OCCLUDE_*` codes, rng[, shift (W, 2)
    [, no_touch (W,) bool[, noise_id (W,) int32]]]) -> outputs, a `Rollout`: callable (jitted) and
    `.compile(...)`-able ahead of time.

    A run trained with `data.saliency_source = "nodes"` sees, as its saliency, the maps of the 44
    tactile nodes placed by forward kinematics from the worlds' joint angles, their readings as
    magnitudes (`observation.node_saliency` with the env's cameras and saliency config: what the
    exported artifact and the robot runtime render), not the env's dense-contact maps; the
    recorded frames show those node maps too, first_obs keeps the env's.

    `per_episode_shift`: the policy sees world w's saliency maps shifted by shift[w] = (dx, dy)
    pixels (`saliency.shift_saliency`, wrapping; fixed within the episode; Table 4's
    misalignment), the RGB unchanged; recorded frames and first_obs show the env's aligned maps.
    Without it the shift input is ignored (and may be left out).

    `no_touch[w]`: world w's policy input has no touch (`observation.without_touch`: all-zero
    saliency maps and zero tactile readings in every observed frame; the "occluded_no_touch"
    condition); its physics, env state, recorded frames and first_obs are untouched. Default: all
    False.

    Sampling noise is per world: the policy's key for world w at step t is `fold_in(k_t,
    noise_id[w])` with k_t step t's split of rng (the same in every world and shard), used through
    `jax.vmap` of the policy over the worlds, so two worlds with the same noise_id get the same
    noise whatever their place in the batch, their shard, their condition or the other worlds
    (evaluation passes the state's index: "occluded" and "occluded_no_touch" of one state differ
    in their input only by touch; their later states may still differ by rounding, as two worlds
    of one batched physics step with the same actions need not round alike). Default:
    noise_id[w] = w.

    Outputs: {"success": (W,) bool, "error": (W,) int32, "solver_limited": (W,) bool,
    "first_obs": raw obs at reset, "first_chunk": (W, n_action_steps, 22) the actions planned at
    step 0 (before the physics of the worlds can diverge: for checks of the policy's input and
    noise), "final_qpos": (W, nq) MuJoCo qpos after the last step,
    "rgb": (F, R, C, H, W, 3) uint8, "saliency": (F, R, C, H, W) uint8, "frame_success": (F, R) bool
    (succeeded by that frame)} for the R = len(record_worlds) recorded worlds, one frame after each
    block of k = `video_every` steps (F = T // k).

    `policies` = K > 1 rolls out K policies of one architecture at once (K seeds of a config):
    `variables` then carry a leading axis of K, and each shard's worlds are K equal consecutive
    groups, group k driven by policy k (`world_layout` maps (policy, slot) to a world); the
    chunks of the K policies come from one `jax.vmap` of the policy over that axis, each with its
    own sampling key. K = 1 is the single policy, with variables as they are.
    """
    from rgbs_jax.observation import policy_obs
    from rgbs_jax.policy import temporal_ensemble_init, temporal_ensemble_step

    augment = cfg.data.augment_config()
    pc = policy.config
    t_o, n_exec = pc.obs_horizon, pc.n_action_steps
    vstep = jax.vmap(env.step)
    n_pol = int(policies)
    if n_pol < 1 or env.worlds_per_shard % n_pol:
        raise ValueError(
            f"policies must be a positive divisor of the worlds per shard ({env.worlds_per_shard}), got {policies}"
        )
    record_worlds = [int(j) for j in record_worlds]
    bad = [j for j in record_worlds if not 0 <= j < env.config.num_worlds]
    if bad or not record_worlds:
        raise ValueError(
            f"record_worlds must be non-empty indices in [0, {env.config.num_worlds}), got {record_worlds}"
        )

    # Temporal ensembling (ACT's option, `rgbs_jax.policy.temporal_ensemble_step`): a window
    # predicted every step and the overlapping predictions averaged, instead of the action queue.
    ensemble = policy.temporal_ensemble_coeff
    predict_fn = policy.predict_action_chunk if ensemble is None else policy.predict_ensemble_window

    def predict_one(variables, obs, key):  # one world's chunk, from its own key
        one = jax.tree_util.tree_map(lambda x: x[None], obs)
        return predict_fn(variables, one, key)[0]

    per_world = jax.vmap(predict_one, in_axes=(None, 0, 0))

    def predict(variables, obs, keys):  # keys (W, 2)
        if n_pol == 1:
            return per_world(variables, obs, keys)
        grouped = jax.tree_util.tree_map(lambda x: x.reshape((n_pol, x.shape[0] // n_pol) + x.shape[1:]), (obs, keys))
        chunk = jax.vmap(per_world)(variables, *grouped)
        return chunk.reshape((-1,) + chunk.shape[2:])

    # Each shard records the same local worlds; the requested ones are picked after the gather.
    per = env.worlds_per_shard
    local = sorted({j % per for j in record_worlds})
    pick = [(j // per) * len(local) + local.index(j % per) for j in record_worlds]
    rec = jnp.asarray(local, jnp.int32)
    k = max(1, int(video_every))
    n_blocks, tail = divmod(num_steps, k)

    node_maps = None
    if cfg.data.saliency_source == "nodes" and getattr(env, "tactile", None) is not None:
        # a policy trained on node saliency sees node saliency (the exported artifact's rendering)
        node_maps = node_saliency_maps(env)

    def observe(s, shift, no_touch):
        obs = s.obs if node_maps is None else {**s.obs, "saliency": node_maps(s.obs)}
        return rollout_observation(obs, normalizer, shift if per_episode_shift else None, no_touch)

    def run_shard(variables, init, occluded, rng, shift, no_touch, noise_id):
        s = jax.vmap(env.reset_to)(init, occluded)
        first = dict(s.obs)
        hist = jax.tree_util.tree_map(lambda x: jnp.repeat(x[:, None], t_o, axis=1), observe(s, shift, no_touch))
        queue = jnp.zeros((init.shape[0], n_exec, pc.action_dim), jnp.float32)
        if ensemble is not None:  # the ensemble's state takes the queue's place in the carry
            queue = temporal_ensemble_init(init.shape[0], pc.action_horizon - pc.action_start, pc.action_dim)

        def control_step(carry, t):
            s, hist, queue, rng, first_chunk = carry
            hist = jax.tree_util.tree_map(
                lambda h, c: jnp.concatenate([h[:, 1:], c[:, None]], axis=1), hist, observe(s, shift, no_touch)
            )
            rng, key = jax.random.split(rng)

            def plan(_):
                obs = policy_obs(
                    hist["rgb"],
                    hist["saliency"],
                    hist["proprio"],
                    hist["tactile"],
                    augment=augment,
                    fusion=cfg.policy.fusion,
                    rng=key,
                    train=False,
                )
                keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(noise_id)  # (W, 2): one stream per world
                chunk = predict(variables, obs, keys)  # (W, n_exec, 22) normalized
                return normalizer.unnormalize("action", chunk)

            if ensemble is not None:
                window = plan(None)
                queue, action = temporal_ensemble_step(queue, window, ensemble)
                first_chunk = jnp.where(t == 0, window[:, :n_exec], first_chunk)
                s = vstep(s, action)
                return (s, hist, queue, rng, first_chunk), None
            queue = jax.lax.cond(t % n_exec == 0, plan, lambda _: queue, None)
            first_chunk = jnp.where(t == 0, queue, first_chunk)
            s = vstep(s, queue[:, t % n_exec])
            return (s, hist, queue, rng, first_chunk), None

        def block(carry, b):
            carry, _ = jax.lax.scan(control_step, carry, b * k + jnp.arange(k))
            o = carry[0].obs
            sal = o["saliency"][rec] if node_maps is None else node_maps({k: o[k][rec] for k in ("proprio", "tactile")})
            frame = (
                jnp.round(o["rgb"][rec] * 255).astype(jnp.uint8),
                jnp.round(sal * 255).astype(jnp.uint8),
                carry[0].ever_success[rec],
            )
            return carry, frame

        # num_steps = n_blocks * k + tail: a frame after every block of k steps, then the tail.
        first_chunk = jnp.zeros((init.shape[0], n_exec, pc.action_dim), jnp.float32)
        carry, (rgb, sal, frame_success) = jax.lax.scan(block, (s, hist, queue, rng, first_chunk), jnp.arange(n_blocks))
        if tail:
            carry, _ = jax.lax.scan(control_step, carry, n_blocks * k + jnp.arange(tail))
        s = carry[0]
        return {
            "success": s.ever_success,
            "error": s.error,
            "solver_limited": s.solver_limited,
            "first_obs": first,
            "first_chunk": carry[4],
            "final_qpos": s.data.qpos,
            "rgb": rgb,
            "saliency": sal,
            "frame_success": frame_success,
        }

    w, r, frames = P(SHARD_AXIS), P(), P(None, SHARD_AXIS)  # frames are (F, recorded worlds, ...)
    sharded = env.shard_map(
        run_shard,
        in_specs=(r, w, w, r, w, w, w),
        out_specs={
            "success": w,
            "error": w,
            "solver_limited": w,
            "first_obs": w,
            "first_chunk": w,
            "final_qpos": w,
            "rgb": frames,
            "saliency": frames,
            "frame_success": frames,
        },
    )
    pick_arr = jnp.asarray(pick, jnp.int32)

    def run(variables, init, occluded, rng, shift, no_touch, noise_id):
        out = sharded(variables, init, occluded, rng, shift, no_touch, noise_id)
        for key in ("rgb", "saliency", "frame_success"):
            out[key] = out[key][:, pick_arr]
        return out

    jitted = jax.jit(run)
    made_for = dict(
        per_episode_shift=per_episode_shift,
        num_steps=num_steps,
        record_worlds=record_worlds,
        video_every=k,
        policies=n_pol,
    )
    if env.mesh is None:
        return Rollout(jitted, **made_for)
    repl, by_world = NamedSharding(env.mesh, r), NamedSharding(env.mesh, w)

    def place_on_mesh(variables, init, occluded, rng, shift, no_touch, noise_id):  # on the env's devices
        return (
            jax.device_put(variables, repl),
            jax.device_put(init, by_world),
            jax.device_put(occluded, by_world),
            jax.device_put(rng, repl),
            jax.device_put(shift, by_world),
            jax.device_put(no_touch, by_world),
            jax.device_put(noise_id, by_world),
        )

    return Rollout(jitted, place_on_mesh, **made_for)


class Rollout:
    """`make_rollout`'s rollout: `run(variables, init, occluded, rng, shift=None, no_touch=None,
    noise_id=None)` (occluded: (W,) bools or `OCCLUDE_*` codes, passed as int32 codes) jits on
    first use (as a jitted function does); `run.compile(...)` with the same arguments compiles it
    ahead of time for arguments like these and returns the compiled callable (same arguments,
    never compiles again). `shift` (W, 2) int32 saliency shifts per world (None: zeros; used only
    by a rollout made with per_episode_shift); `no_touch` (W,) bool, touch removed from the
    policy's input (None: all False); `noise_id` (W,) int32 sampling-noise stream of each world
    (None: the world's index). A sharded env's rollout first places the inputs on its mesh, both
    ways. What it was made for (`make_rollout`'s arguments): `per_episode_shift` (whether the
    policy sees the shift input), `num_steps`, `record_worlds`, `video_every` and `policies` (K);
    `serves` tells whether it runs an evaluation's episodes as a rollout made for that would."""

    def __init__(
        self,
        jitted,
        place=None,
        per_episode_shift: bool = False,
        num_steps: int | None = None,
        record_worlds: Sequence[int] = (),
        video_every: int = 1,
        policies: int = 1,
    ):
        self.jitted = jitted
        self.place = place or (lambda *args: args)
        self.per_episode_shift = bool(per_episode_shift)
        self.num_steps = num_steps
        self.record_worlds = tuple(int(j) for j in record_worlds)
        self.video_every = int(video_every)
        self.policies = int(policies)

    def serves(
        self, num_steps: int, record_worlds: Sequence[int], video_every: int, per_episode_shift: bool, policies: int
    ) -> bool:
        """Whether this rollout runs episodes of `num_steps` steps of `policies` policies, with
        (per_episode_shift) or without per-episode saliency shifts, recording at least the worlds
        `record_worlds` every `video_every` steps (nothing recorded: any recording will do)."""
        record_worlds = [int(j) for j in record_worlds]
        return (
            self.num_steps == num_steps
            and self.per_episode_shift == bool(per_episode_shift)
            and self.policies == policies
            and set(record_worlds) <= set(self.record_worlds)
            and (not record_worlds or self.video_every == max(1, int(video_every)))
        )

    @staticmethod
    def _inputs(variables, init, occluded, rng, shift=None, no_touch=None, noise_id=None):
        """The jitted function's arguments: occlusion as int32 codes (bools: False never, True from
        the start), the per-world defaults filled in."""
        w = np.shape(init)[0]
        shift = np.zeros((w, 2), np.int32) if shift is None else np.asarray(shift, np.int32)
        no_touch = np.zeros((w,), bool) if no_touch is None else np.asarray(no_touch, bool)
        noise_id = np.arange(w, dtype=np.int32) if noise_id is None else np.asarray(noise_id, np.int32)
        for name, x, shape in (("shift", shift, (w, 2)), ("no_touch", no_touch, (w,)), ("noise_id", noise_id, (w,))):
            if x.shape != shape:
                raise ValueError(f"{name} must have shape {shape} (one per world), got {x.shape}")
        return variables, init, np.asarray(occluded).astype(np.int32), rng, shift, no_touch, noise_id

    def __call__(self, *args, **kw):
        return self.jitted(*self.place(*self._inputs(*args, **kw)))

    def compile(self, *args, **kw):
        compiled = self.jitted.lower(*self.place(*self._inputs(*args, **kw))).compile()
        place, inputs = self.place, self._inputs

        def run_compiled(*args, **kw):
            return compiled(*place(*inputs(*args, **kw)))

        run_compiled.compiled = compiled
        return run_compiled


def world_layout(num_worlds: int, worlds_per_shard: int, policies: int) -> np.ndarray:
    """(K, num_worlds // K) world index of each policy's slots in a rollout of K policies
    (`make_rollout(policies=K)`): every shard holds K consecutive groups of worlds, group k
    driven by policy k, so slot i of policy k is world `shard * worlds_per_shard + k * m + i % m`
    with m = worlds_per_shard // K and shard = i // m."""
    k_n, m = int(policies), worlds_per_shard // int(policies)
    slots = np.arange(num_worlds // k_n)
    shard, j = slots // m, slots % m
    return np.stack([shard * worlds_per_shard + k * m + j for k in range(k_n)])


def episode_shift(seed: int, state_index: int, pixels: int) -> tuple[int, int]:
    """The (dx, dy) saliency shift of evaluation state `state_index` in Table 4's misalignment
    ablation: `pixels` long (rounded to whole pixels) in a direction drawn from (seed,
    state_index), so a state gets the same shift in every condition and for every policy."""
    if not pixels:
        return (0, 0)
    angle = np.random.default_rng([int(seed), 4, int(state_index)]).uniform(0.0, 2.0 * np.pi)
    return (int(round(pixels * np.cos(angle))), int(round(pixels * np.sin(angle))))


def eval_dir_name(
    saliency=None,
    random_shift: int = 0,
    conditions: Sequence[str] | None = None,
    dtype: str | None = None,
    inference_weights: str | None = None,
) -> str:
    """A run's evaluation directory: "eval", with the ablation in its name when there is one
    (`saliency`: a SaliencyConfig override; `random_shift`: Table 4's per-episode shift in px;
    `conditions`: other conditions than the run's own, e.g. "eval_occluded_after_touch";
    `dtype` / `inference_weights`: the networks' inference precision, e.g. "eval_bfloat16_int8"),
    so that such an evaluation never replaces the run's full one in eval/."""
    name = "eval"
    if dtype:
        name += f"_{dtype}"
    if inference_weights and inference_weights != "dtype":
        name += f"_{inference_weights}"
    if saliency is not None:
        name += f"_{saliency.mode}_shift{saliency.shift[0]}_{saliency.shift[1]}"
    if random_shift:
        name += f"_random_shift{int(random_shift)}px"
    if conditions:
        name += "_" + "_".join(conditions)
    return name


def _check_same_setup(loadeds, config=None, normalizer=None) -> None:
    """K policies evaluated in one rollout must share everything but their seed and name: the
    task, the data and observation settings, the network and the normalizer (ValueError naming
    the first field that differs). `config` / `normalizer`: those of the `Evaluator` they run
    on (None: the first policy's)."""
    ref = loadeds[0]
    ref_name = ref.path if config is None else "the evaluator"
    ref_cfg = (ref.config if config is None else config).to_dict()
    ref_normalizer = ref.normalizer if normalizer is None else normalizer
    ref_norm = None
    for lp in loadeds[0 if config is not None else 1 :]:
        d = lp.config.to_dict()
        for sec in ("task", "policy", "data", "saliency", "eval"):
            if d.get(sec) != ref_cfg.get(sec):
                raise ValueError(
                    f"policies evaluated together must share config field {sec!r}: "
                    f"{ref_name} has {ref_cfg.get(sec)!r}, {lp.path} has {d.get(sec)!r}"
                )
        if lp.normalizer is ref_normalizer:
            continue
        ref_norm = ref_normalizer.to_dict() if ref_norm is None else ref_norm
        if lp.normalizer.to_dict() != ref_norm:
            raise ValueError(
                f"policies evaluated together must share their normalizer (one dataset): "
                f"{ref_name} and {lp.path} differ"
            )


def _positive_int(name: str, value, low: int = 1) -> None:
    """Refuses a value that is not None or an int >= low (ValueError naming the field and value)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low):
        raise ValueError(f"EvalRequest.{name} must be None or an int >= {low}, got {name}={value!r}")


@dataclasses.dataclass(frozen=True)
class EvalRequest:
    """What one closed-loop evaluation runs (module docstring): which episodes, how long, what is
    recorded. Each field None where the run's EvalConfig (`config.eval`) decides (`resolved`).

    Attributes:
      conditions: distinct names from `CONDITIONS` ("normal", "occluded", "occluded_after_touch",
        "occluded_no_touch"), all run in one compiled rollout.
      states: "all" | "demo_range" | "outer_ring" (`envs.tasks.base.select_eval_states`).
      episodes: N of the selected states (None: all of them): for states="all" the first N, else
        N spread over the selection.
      steps: control steps per episode (None: the config's, else the task's episode_steps).
      seed: the evaluation seed (>= 0) of the sampling noise and of random_shift's directions.
      videos: episodes per condition recorded for the videos (those of the first batch).
      video_every: control steps between two recorded frames.
      random_shift: Table 4's misalignment: > 0 shifts each episode's saliency maps, as the
        policy sees them, by that many pixels in a random direction, fixed within the episode
        (`episode_shift`: the same shift for a state under every condition and for every
        policy); recorded per episode as "shift". 0: none (not a config field).
    """

    conditions: tuple[str, ...] | None = None
    states: str | None = None
    episodes: int | None = None
    steps: int | None = None
    seed: int | None = None
    videos: int | None = None
    video_every: int | None = None
    random_shift: int = 0

    def __post_init__(self):
        if self.conditions is not None:
            conds = tuple(self.conditions) if isinstance(self.conditions, (list, tuple)) else self.conditions
            if (
                not isinstance(conds, tuple)
                or not conds
                or any(c not in CONDITIONS for c in conds)
                or len(set(conds)) != len(conds)
            ):
                raise ValueError(
                    f"EvalRequest.conditions must be distinct names from {list(CONDITIONS)}, got "
                    f"conditions={self.conditions!r}"
                )
            object.__setattr__(self, "conditions", conds)
        if self.states is not None and self.states not in EVAL_STATES:
            raise ValueError(f"EvalRequest.states must be one of {list(EVAL_STATES)}, got states={self.states!r}")
        for name in ("episodes", "steps", "video_every"):
            _positive_int(name, getattr(self, name))
        for name in ("seed", "videos"):
            _positive_int(name, getattr(self, name), 0)
        rs = self.random_shift
        if isinstance(rs, bool) or not isinstance(rs, (int, np.integer)) or rs < 0:
            raise ValueError(f"EvalRequest.random_shift must be an int >= 0 (pixels), got random_shift={rs!r}")

    def replace(self, **kw) -> EvalRequest:
        return dataclasses.replace(self, **kw)

    def resolved(self, eval_config) -> EvalRequest:
        """This request with the fields left None taken from `eval_config` (an EvalConfig);
        episodes and steps stay None where the config has none (all states; the task's steps)."""
        ec = eval_config
        pick = lambda mine, theirs: theirs if mine is None else mine  # noqa: E731
        return EvalRequest(
            conditions=pick(self.conditions, ec.conditions),
            states=pick(self.states, ec.states),
            episodes=pick(self.episodes, ec.episodes),
            steps=pick(self.steps, ec.steps),
            seed=pick(self.seed, ec.seed),
            videos=pick(self.videos, ec.videos),
            video_every=pick(self.video_every, ec.video_every),
            random_shift=self.random_shift,
        )


REQUEST_FIELDS = tuple(f.name for f in dataclasses.fields(EvalRequest))
EVALUATOR_OPTIONS = ("env", "worlds", "devices", "saliency")


def split_options(options: dict) -> tuple[dict, InferenceSettings, EvalRequest]:
    """The keyword options of `evaluate_policies` / `evaluate_runs` (and of the training job's
    eval_overrides) as (the `Evaluator`'s env options {env, worlds, devices, saliency}, its
    InferenceSettings overrides, the EvalRequest); a None value leaves its default. TypeError
    naming an unknown option."""
    settings = tuple(f.name for f in dataclasses.fields(InferenceSettings))
    unknown = sorted(set(options) - set(REQUEST_FIELDS) - set(settings) - set(EVALUATOR_OPTIONS))
    if unknown:
        raise TypeError(
            f"unknown evaluation option {unknown[0]!r}; known: "
            f"{sorted([*EVALUATOR_OPTIONS, *settings, *REQUEST_FIELDS])}"
        )
    given = {k: v for k, v in options.items() if v is not None}
    return (
        {k: v for k, v in given.items() if k in EVALUATOR_OPTIONS},
        InferenceSettings(**{k: v for k, v in given.items() if k in settings}),
        EvalRequest(**{k: v for k, v in given.items() if k in REQUEST_FIELDS}),
    )


@dataclasses.dataclass
class CompiledRollout:
    """An `Evaluator`'s rollout and its ahead-of-time compiled callable (`Rollout.compile`; None
    until first used)."""

    rollout: Rollout
    compiled: object = None


@dataclasses.dataclass(frozen=True)
class _Plan:
    """One request's episodes: the task, the evaluation states' indices, whether each state lies
    in the demonstration range, the steps and the (condition, state index) jobs, grouped by
    condition (`episodes` each)."""

    task: object
    state_idx: np.ndarray
    in_demo: np.ndarray
    episodes: int
    steps: int
    jobs: list


class Evaluator:
    """The closed-loop evaluation of K policies of one setup (module docstring; K > 1: seeds of
    one config, same task, data, saliency, evaluation settings, architecture and normalizer, in
    one compiled rollout of K times the worlds, each policy on its own copy of the episodes,
    `make_rollout(policies=K)`). It owns the env, the policy with its inference settings and the
    compiled rollouts: each is built on first use and serves every later `run` it fits
    (`Rollout.serves`: same steps, shifts and K, the recorded worlds among its own), so periodic
    evaluations during training and the final one compile once.

    Args:
      config: the runs' TrainConfig (the first policy's); normalizer: their Normalizer.
      policy_config: the PolicyConfig the checkpoints hold (default config.policy_config).
      policies: K, the number of policies of every `run`.
      env: an `Env` to use (its num_worlds is the batch, for all K policies together; built on
        the first `run` if None).
      worlds: worlds per rollout when the env is built here (None: all episodes x conditions x K
        of the first run, at most 256; rounded up to a multiple of K x the devices).
      devices: devices to shard the worlds over when the env is built here (None: all local
        GPUs, else the first local device).
      saliency: a SaliencyConfig for the env (ablations; None: the training one; needs env=None).
      inference: `InferenceSettings` overrides (None fields, or None: the run's,
        `InferenceSettings.for_run`).
    """

    def __init__(
        self,
        config,
        normalizer,
        *,
        policy_config=None,
        policies: int = 1,
        env=None,
        worlds: int | None = None,
        devices=None,
        saliency=None,
        inference=None,
    ):
        from rgbs_jax.policy import Policy

        if isinstance(policies, bool) or not isinstance(policies, int) or policies < 1:
            raise ValueError(f"policies must be a positive int, got policies={policies!r}")
        self.config, self.normalizer, self.num_policies = config, normalizer, policies
        overrides = InferenceSettings() if inference is None else inference
        self.inference = InferenceSettings.for_run(config, **overrides.to_dict())
        # refuses the diffusion-only settings for other heads before an env is built
        self.policy_config = self.inference.apply(config.policy_config if policy_config is None else policy_config)
        self.policy = Policy(self.policy_config)
        self.saliency, self.devices, self.worlds = saliency, devices, worlds
        self.env = None
        self.rollouts: list[CompiledRollout] = []
        self._quantize = None
        if env is not None:
            self._check_env(env)
            self.env = env
        elif worlds is not None and (isinstance(worlds, bool) or not isinstance(worlds, int) or worlds < 1):
            raise ValueError(f"worlds must be positive, got {worlds}")

    @classmethod
    def for_policies(cls, loadeds: Sequence[ckpt.LoadedPolicy], **kw) -> Evaluator:
        """The evaluator of these K loaded policies (`checkpoint.load_policy`; checked to share
        their setup), made from the first one's config, normalizer and policy config."""
        loadeds = list(loadeds)
        if not loadeds:
            raise ValueError("an evaluation needs at least one policy, got none")
        _check_same_setup(loadeds)
        lp = loadeds[0]
        return cls(lp.config, lp.normalizer, policy_config=lp.policy_config, policies=len(loadeds), **kw)

    def check_options(self, inference: InferenceSettings | None = None, *, env=None, **env_options) -> None:
        """Refuses (ValueError naming them) env or inference options that this evaluator was not
        made with: a caller that keeps it across calls may repeat them (its env, adopted if it
        had none yet; worlds, devices and saliency as it was made with; inference overrides that
        resolve to its own)."""
        for name, value in env_options.items():
            if name not in ("worlds", "devices", "saliency"):
                raise TypeError(f"unknown evaluator option {name!r}")
            if value != getattr(self, name):
                raise ValueError(
                    f"{name}={value!r} but the given evaluator (or cache) was made with "
                    f"{name}={getattr(self, name)!r}: pass a new one"
                )
        if env is not None and env is not self.env:
            if self.env is not None:
                raise ValueError("env is not the env of the given evaluator (or cache): pass a new one")
            self._check_env(env)
            self.env = env
        if inference is not None and InferenceSettings.for_run(self.config, **inference.to_dict()) != self.inference:
            raise ValueError(
                f"inference settings {inference} differ from the given evaluator's {self.inference}: pass a new one"
            )

    @property
    def inference_record(self) -> dict:
        """The networks' precision as results.json records it: {"dtype", "weights"}."""
        pc = self.policy_config
        return {"dtype": pc.dtype, "weights": getattr(pc.head_config, "inference_weights", "dtype")}

    def _check_env(self, env) -> None:
        cfg, n_pol = self.config, self.num_policies
        if self.saliency is not None:
            raise ValueError("saliency overrides need a new env: pass env=None")
        if env.image_size != cfg.data.image_size:
            raise ValueError(f"env image_size {env.image_size} != the run's data.image_size {cfg.data.image_size}")
        if self.worlds is not None and self.worlds != env.config.num_worlds:
            raise ValueError(f"worlds={self.worlds} but the given env has num_worlds={env.config.num_worlds}")
        if env.worlds_per_shard % n_pol:
            raise ValueError(
                f"{n_pol} policies need an env whose worlds per shard ({env.worlds_per_shard}) divide by {n_pol}"
            )

    def _env_for(self, num_jobs: int):
        """The env, built on the first run: `worlds` (default all of its jobs x K, at most 256)
        rounded up to a multiple of the devices x K."""
        if self.env is not None:
            return self.env
        from rgbs_jax.sim import make_env

        cfg, n_pol, devices = self.config, self.num_policies, self.devices
        if devices is None:  # all local GPUs; one device otherwise (host devices can't shard rendering)
            devices = jax.local_devices()
            if any(d.platform != "gpu" for d in devices):
                devices = devices[:1]
        devices = list(devices)
        if not devices:
            raise ValueError("devices must name at least one device, got []")
        unit = len(devices) * n_pol
        worlds = self.worlds or min(num_jobs * n_pol, max(256, unit))
        worlds = -(-worlds // unit) * unit  # a multiple of the devices x the policies
        self.env = make_env(
            cfg.task,
            num_worlds=worlds,
            image_size=cfg.data.image_size,
            saliency_config=self.saliency or cfg.saliency,
            devices=devices,
            solver_iterations=cfg.eval.solver_iterations,
            physics=cfg.physics,
        )
        return self.env

    def _plan(self, request: EvalRequest) -> _Plan:
        """The episodes of a resolved request: its states' indices (ValueError for more
        episodes than the set has), the steps, the jobs."""
        from envs.tasks import get_task
        from envs.tasks.base import in_demo_range, select_eval_states, take_eval_states

        task = get_task(self.config.task)
        selected = select_eval_states(task, request.states)
        episodes = request.episodes or len(selected)
        if not 1 <= episodes <= len(selected):
            raise ValueError(
                f"episodes must be in [1, {len(selected)}] (the task's {request.states!r} evaluation "
                f"states: {len(selected)} of {len(task.eval_states)}), got {episodes}"
            )
        state_idx = take_eval_states(selected, episodes, spread=request.states != "all")
        jobs = [(c, int(i)) for c in request.conditions for i in state_idx]  # (condition, index into eval_states)
        return _Plan(
            task=task,
            state_idx=state_idx,
            in_demo=in_demo_range(task),
            episodes=episodes,
            steps=request.steps or task.episode_steps,
            jobs=jobs,
        )

    def rollout_for(
        self, steps: int, record: Sequence[int], video_every: int, per_episode_shift: bool, make: bool = True
    ) -> CompiledRollout | None:
        """The rollout serving these settings (`Rollout.serves`): the first one that does, else
        (make) a new one (`make_rollout`, recording `record` or world 0), kept for later runs."""
        for cr in self.rollouts:
            if cr.rollout.serves(steps, record, video_every, per_episode_shift, self.num_policies):
                return cr
        if not make:
            return None
        run = make_rollout(
            self.env,
            self.policy,
            self.config,
            self.normalizer,
            steps,
            tuple(record) or (0,),
            video_every,
            policies=self.num_policies,
            per_episode_shift=per_episode_shift,
        )
        return self.add_rollout(run)

    def add_rollout(self, rollout: Rollout, compiled=None) -> CompiledRollout:
        """Adds a rollout made for this evaluator's env and policies (`make_rollout`; `compiled`:
        its `Rollout.compile` callable, if already compiled), tried before those built here."""
        cr = CompiledRollout(rollout, compiled)
        self.rollouts.insert(0, cr)
        return cr

    def _variables(self, loadeds):
        """The K policies' variables as the rollout takes them: stacked on a leading axis for
        K > 1, the U-Net's kernels quantized once for int8 inference (each policy's with its own
        scales; a bfloat16 config computes in bfloat16 from the float32 weights: the actions of
        bfloat16-stored ones)."""
        n_pol = self.num_policies
        variables = (
            loadeds[0].variables
            if n_pol == 1
            else jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[lp.variables for lp in loadeds])
        )
        if getattr(self.policy_config.head_config, "inference_weights", "dtype") == "int8":
            if self._quantize is None:
                quantize = self.policy.inference_variables
                self._quantize = jax.jit(quantize if n_pol == 1 else jax.vmap(quantize))
            variables = self._quantize(variables)
        return variables

    def run(
        self,
        loadeds: Sequence[ckpt.LoadedPolicy],
        request: EvalRequest | None = None,
        *,
        progress: bool = True,
        on_batch=None,
    ) -> list[EvalResult]:
        """Closed-loop success of the K policies `loadeds` (`checkpoint.load_policy`, or the EMA
        weights during training) on `request` (None: the config's evaluation), one `EvalResult`
        each. Each policy samples with its own key (a split of the rollout's). `on_batch` is
        called after every batch with the per-episode results so far, a list per policy
        (copies)."""
        loadeds = list(loadeds)
        if len(loadeds) != self.num_policies:
            raise ValueError(f"this evaluator runs {self.num_policies} policies at once, got {len(loadeds)}")
        _check_same_setup(loadeds, self.config, self.normalizer)
        req = (request or EvalRequest()).resolved(self.config.eval)
        plan = self._plan(req)
        env = self._env_for(len(plan.jobs))
        n_pol, worlds = self.num_policies, env.config.num_worlds
        per_pol = worlds // n_pol  # episodes of each policy per rollout
        layout = world_layout(worlds, env.worlds_per_shard, n_pol)  # (K, per_pol) world of each slot
        # Record the first `videos` episodes of each condition (jobs are grouped by condition,
        # `episodes` each) that fall in the first batch, for every policy.
        rec_jobs = [j for j in range(len(plan.jobs)) if j % plan.episodes < req.videos and j < per_pol]
        needed = tuple(int(layout[k, j]) for k in range(n_pol) for j in rec_jobs)
        cr = self.rollout_for(plan.steps, needed, req.video_every, req.random_shift > 0)
        variables, rng = self._variables(loadeds), jax.random.PRNGKey(req.seed)
        batches = _Batches(plan, req, layout, worlds, per_pol, variables, rng)
        what = f"{n_pol} policies x {per_pol}" if n_pol > 1 else f"{worlds}"
        compile_s = _compile(cr, batches.inputs(0)[1], f"{what} worlds x {plan.steps} steps", progress)
        got = _Collected(plan, layout, rec_jobs, cr.rollout.record_worlds)
        run_s = 0.0
        for b0 in range(0, len(plan.jobs), per_pol):
            batch, args = batches.inputs(b0)
            t0 = time.perf_counter()
            out = jax.device_get(cr.compiled(*args))
            dt = time.perf_counter() - t0
            run_s += dt
            if progress:
                who = f" x {n_pol} policies" if n_pol > 1 else ""
                print(
                    f"  evaluated episodes {b0 + 1}-{b0 + len(batch)} of {len(plan.jobs)}{who} in {dt:.1f} s",
                    flush=True,
                )
            got.add(b0, batch, args, out)
            if on_batch is not None:
                on_batch([[dict(r) for r in res] for res in got.results])
        n_batches = -(-len(plan.jobs) // per_pol)
        speed = n_batches * worlds * plan.steps / run_s
        return [
            _eval_result(
                got.results[k],
                got.frames[k],
                got.frame_success[k],
                got.first_obs[k],
                req,
                plan,
                speed,
                compile_s,
                run_s,
                f" ({lp.path})" if n_pol > 1 else "",
                progress,
            )
            for k, lp in enumerate(loadeds)
        ]


def _compile(cr: CompiledRollout, args, what: str, progress: bool) -> float:
    """Compiles the rollout ahead of time for arguments like `args` unless it was (so that every
    batch's run is timed alone); returns the seconds it took (0: compiled before)."""
    if cr.compiled is not None:
        return 0.0
    t0 = time.perf_counter()
    cr.compiled = cr.rollout.compile(*args)
    compile_s = time.perf_counter() - t0
    if progress:
        print(f"  compiled the rollout ({what}) in {compile_s:.1f} s")
    return compile_s


class _Collected:
    """What a run's batches gave, per policy: the per-episode results, the recorded frames and
    their success flags per condition (first batch), the first observations (first batch)."""

    def __init__(self, plan: _Plan, layout, rec_jobs: list, record: tuple):
        n_pol = len(layout)
        self.plan, self.layout, self.rec_jobs, self.record = plan, layout, rec_jobs, record
        self.results = [[] for _ in range(n_pol)]
        self.frames = [{} for _ in range(n_pol)]
        self.frame_success = [{} for _ in range(n_pol)]
        self.first_obs = [None] * n_pol

    def add(self, b0: int, batch: list, args, out: dict) -> None:
        """One batch's outputs (`out`, on the host) for its jobs `batch` run with `args`."""
        init, occl, shift, no_touch = args[1], args[2], args[4], args[5]
        for k, ws in enumerate(self.layout):
            if b0 == 0:
                self.first_obs[k] = {
                    **jax.tree_util.tree_map(lambda x: x[ws], out["first_obs"]),
                    "occlusion": occl[ws],
                    "occluded": occl[ws] == OCCLUDE_FROM_START,
                    "no_touch": no_touch[ws],
                }
                self._add_frames(k, ws, out)
            for slot, (c, i) in enumerate(batch):
                w = int(ws[slot])
                err = int(out["error"][w])
                self.results[k].append(
                    {
                        "condition": c,
                        "index": i,
                        "init": [float(x) for x in init[w]],
                        "in_demo_range": bool(self.plan.in_demo[i]),
                        "success": bool(out["success"][w]) and not err,  # errors are failures
                        "error": err,
                        "solver_limited": bool(out["solver_limited"][w]),
                        "shift": [int(x) for x in shift[w]],
                        "no_touch": bool(no_touch[w]),
                    }
                )

    def _add_frames(self, k: int, ws, out: dict) -> None:
        """Policy k's recorded episodes of the first batch, by condition."""
        frames, success = self.frames[k], self.frame_success[k]
        for j in self.rec_jobs:
            c = self.plan.jobs[j][0]
            r = self.record.index(int(ws[j]))
            rgb_f, sal_f = frames.get(c, ([], []))
            frames[c] = (rgb_f + [out["rgb"][:, r]], sal_f + [out["saliency"][:, r]])
            success[c] = success.get(c, []) + [out["frame_success"][:, r]]


class _Batches:
    """The rollout's inputs for each batch of a plan's jobs: `per_pol` episodes per policy (the
    last batch padded with repeats), every policy on the same episodes."""

    def __init__(self, plan: _Plan, req: EvalRequest, layout, worlds: int, per_pol: int, variables, rng):
        self.plan, self.req, self.layout, self.worlds, self.per_pol = plan, req, layout, worlds, per_pol
        self.variables, self.rng = variables, rng

    def inputs(self, b0: int):
        """(the batch's jobs, the rollout's arguments) of the batch starting at job b0."""
        worlds, req, task = self.worlds, self.req, self.plan.task
        batch = self.plan.jobs[b0 : b0 + self.per_pol]
        pad = batch + [batch[-1]] * (self.per_pol - len(batch))
        init = np.zeros((worlds, 2), np.float32)
        occl = np.zeros((worlds,), np.int32)
        shift = np.zeros((worlds, 2), np.int32)
        no_touch = np.zeros((worlds,), bool)
        noise_id = np.zeros((worlds,), np.int32)
        pad_init = np.stack([task.eval_states[i] for _, i in pad])
        pad_occl = [OCCLUSION_OF[c] for c, _ in pad]
        pad_shift = [episode_shift(req.seed, i, req.random_shift) for _, i in pad]
        pad_touch = [c in NO_TOUCH_CONDITIONS for c, _ in pad]
        pad_noise = [i for _, i in pad]  # the state: its episodes share their sampling noise
        for ws in self.layout:  # every policy gets the same episodes
            init[ws], occl[ws], shift[ws], no_touch[ws], noise_id[ws] = (
                pad_init,
                pad_occl,
                pad_shift,
                pad_touch,
                pad_noise,
            )
        return batch, (self.variables, init, occl, self.rng, shift, no_touch, noise_id)


def _eval_result(
    res: list,
    frames: dict,
    frame_success: dict,
    first_obs,
    req: EvalRequest,
    plan: _Plan,
    env_steps_per_s: float,
    compile_s: float,
    run_s: float,
    who: str,
    progress: bool,
) -> EvalResult:
    """One policy's EvalResult from its per-episode results and recorded frames; warns of its
    episodes with simulator errors and notes (progress) those that reached the solver's limit."""
    errs = [r for r in res if r["error"]]
    if errs:
        print(
            f"warning: {len(errs)} episode(s){who} raised simulator errors (counted as failures): "
            f"{[(r['condition'], r['index'], r['error']) for r in errs[:8]]}"
        )
    limited = [r for r in res if r["solver_limited"]]
    if limited and progress:
        print(
            f"note: {len(limited)} episode(s){who} had physics steps that stopped at MuJoCo's solver "
            f"iteration limit (approximate, not failures; raise eval.solver_iterations): "
            f"{[(r['condition'], r['index']) for r in limited[:8]]}"
        )
    conditions = req.conditions
    success = {c: _rate([r for r in res if r["condition"] == c]) for c in conditions}
    by_region = {
        c: {
            reg: _rate([r for r in res if r["condition"] == c and r["in_demo_range"] == (reg == "demo_range")])
            for reg in REGIONS
        }
        for c in conditions
    }
    fr = {c: (np.stack(v[0]), np.stack(v[1])) for c, v in frames.items()}
    fs = {c: np.stack(v).astype(bool) for c, v in frame_success.items()}
    return EvalResult(
        success=success,
        episodes=res,
        frames=fr,
        frame_success=fs,
        video_every=max(1, int(req.video_every)),
        first_obs=first_obs,
        env_steps_per_s=env_steps_per_s,
        num_steps=plan.steps,
        success_by_region=by_region,
        compile_s=compile_s,
        run_s=run_s,
        states=req.states,
    )


def evaluate_policy(loaded: ckpt.LoadedPolicy, *, on_batch=None, **kw) -> EvalResult:
    """Closed-loop success of one trained policy: `evaluate_policies([loaded], **kw)[0]`
    (`on_batch` gets this policy's list of per-episode results)."""
    per_policy = None if on_batch is None else (lambda lists: on_batch(lists[0]))
    return evaluate_policies([loaded], on_batch=per_policy, **kw)[0]


def evaluate_policies(
    loadeds: Sequence[ckpt.LoadedPolicy],
    *,
    evaluator: Evaluator | None = None,
    request: EvalRequest | None = None,
    inference=None,
    progress: bool = True,
    on_batch=None,
    cache: dict | None = None,
    **options,
) -> list[EvalResult]:
    """Closed-loop success of K trained policies (module docstring), one `EvalResult` each:
    `evaluator.run(loadeds, request)`, the evaluator made here (`Evaluator.for_policies`) unless
    given. K > 1 policies (seeds of one config) run in the same compiled rollout.

    Args:
      loadeds: from `checkpoint.load_policy`.
      evaluator: an `Evaluator` of these policies' setup kept across calls (periodic evaluation
        during training: the env and compiled rollouts built once); None: a new one.
      request: the `EvalRequest` (None: the config's evaluation).
      inference: `InferenceSettings` overrides for a new evaluator (None: the run's).
      cache: a dict kept by the caller across calls instead of an evaluator (it keeps the one made
        on the first call under "evaluator").
      options: the request's, the inference settings' and the new evaluator's fields by name
        (episodes=, steps=, conditions=, states=, seed=, videos=, video_every=, random_shift=;
        sampler=, num_inference_steps=, dtype=, inference_weights=, conv1d=,
        hoist_conditioning=; env=, worlds=, devices=, saliency=), over `request` and `inference`
        (None values: not given).
    """
    env_kw, named_settings, named_request = split_options(options)
    request, inference = _merged(request, named_request), _merged(inference, named_settings)
    evaluator = _evaluator_for(loadeds, evaluator, cache, inference, env_kw)
    return evaluator.run(loadeds, request, progress=progress, on_batch=on_batch)


def _evaluator_for(loadeds, evaluator: Evaluator | None, cache: dict | None, inference, env_kw: dict) -> Evaluator:
    """The evaluator given (or kept in `cache["evaluator"]`), checked to have been made with the
    options given again, else a new one for `loadeds` (kept in `cache`)."""
    if evaluator is None and cache is not None:
        evaluator = cache.get("evaluator")
    if evaluator is not None:
        evaluator.check_options(inference, **env_kw)
        return evaluator
    evaluator = Evaluator.for_policies(loadeds, inference=inference, **env_kw)
    if cache is not None:
        cache["evaluator"] = evaluator
    return evaluator


def _merged(base, named):
    """`named` (a dataclass whose fields other than their defaults were given by name) over
    `base`; None where neither says anything (base None and nothing named)."""
    if base is None:
        return None if named == type(named)() else named
    given = {f.name: getattr(named, f.name) for f in dataclasses.fields(named) if getattr(named, f.name) != f.default}
    return dataclasses.replace(base, **given)


def _rate(episodes: list) -> float | None:
    """Success rate of the episodes (None if there are none)."""
    return float(np.mean([r["success"] for r in episodes])) if episodes else None


# ----------------------------------------------------------------------------- outputs


def table_markdown(cfg, success: dict, by_region: dict | None = None) -> str:
    """A Table-1-style row: | Policy | Fusion | <task> Normal | Occlud. | Avg. | (rates in %);
    with `by_region` ({condition: {"demo_range", "outer_ring"}}) two more columns, the rates of
    the episodes inside and outside the demonstration range, one per condition joined by " / "
    ("-" where no episode of that region ran)."""
    conds = [c for c in CONDITIONS if c in success]
    head = f"| Policy | Fusion Mechanism | {cfg.task} " + " | ".join(CONDITION_LABELS[c] for c in conds) + " | Avg. |"
    sep = "|---|---|" + "---:|" * (len(conds) + 1)
    vals = [100 * success[c] for c in conds]
    row = (
        f"| {cfg.policy.head.upper().replace('_', '-')} | {FUSION_LABELS.get(cfg.policy.fusion, cfg.policy.fusion)} | "
        + " | ".join(f"{v:.1f}" for v in vals)
        + f" | {np.mean(vals):.1f} |"
    )
    if by_region is not None:
        which = " / ".join(conds)
        head += f" Demo range ({which}) | Outer ring ({which}) |"
        sep += "---:|" * 2
        for reg in REGIONS:
            rates = [by_region.get(c, {}).get(reg) for c in conds]
            row += " " + " / ".join("-" if v is None else f"{100 * v:.1f}" for v in rates) + " |"
    return "\n".join([head, sep, row])


def paired_tests(episodes: list, conditions: Sequence[str] | None = None) -> list[dict]:
    """McNemar's exact test (`stats.mcnemar_test`) of every pair of conditions that ran, the
    episodes paired by state: [{"a", "b": the conditions (in `CONDITIONS` order), **the test}].
    `conditions`: which to compare (default: all in `episodes`)."""
    from rgbs_jax import stats

    ran = {e["condition"] for e in episodes}
    conds = [c for c in CONDITIONS if c in ran and (conditions is None or c in conditions)]
    out = []
    for j, a in enumerate(conds):
        for b in conds[j + 1 :]:
            xa, xb = stats.paired_episodes(
                [e for e in episodes if e["condition"] == a], [e for e in episodes if e["condition"] == b]
            )
            if xa:
                out.append({"a": a, "b": b, **stats.mcnemar_test(xa, xb)})
    return out


def paired_tests_markdown(tests: list[dict]) -> str:
    """The paired tests as a markdown table (empty string for none)."""
    if not tests:
        return ""
    lines = [
        "| A | B | states | A only | B only | A - B (points) | McNemar exact p |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for t in tests:
        lines.append(
            f"| {t['a']} | {t['b']} | {t['n']} | {t['a_only']} | {t['b_only']} | {100 * t['diff']:+.1f} "
            f"| {t['p_value']:.3g} |"
        )
    return "\n".join(lines)


def bar_chart_png(path: str, success: dict, title: str, episodes: Sequence[dict] | None = None) -> str:
    """Success rate per condition as bars (matplotlib, `rgbs_jax.plots`), each labelled with its
    rate and, given the `episodes` (`EvalResult.episodes`), its episode count and whiskers of the
    95 % Wilson interval (`stats.wilson_interval`). A condition without episodes (rate None) is
    labelled "not run". Returns the path."""
    from rgbs_jax import plots, stats

    conds = list(success)
    fig, axes = plots.figure(max(3.6, 1.4 * len(conds) + 1.2), 3.4)
    ax = axes[0, 0]
    labels = [CONDITION_LABELS.get(c, c) for c in conds]
    for j, c in enumerate(conds):
        v = success[c]
        colour = plots.rgb(CONDITION_COLORS.get(c, (120, 120, 120)))
        if v is None:
            ax.text(j, 2, "not run", ha="center", va="bottom", fontsize=8, color="0.4")
            continue
        ax.bar(j, 100 * v, width=0.62, color=colour)
        top = 100 * v
        if episodes is not None:
            ran = [e for e in episodes if e["condition"] == c]
            if ran:
                lo, hi = stats.wilson_interval(sum(bool(e["success"]) for e in ran), len(ran))
                ax.errorbar(
                    j,
                    100 * v,
                    yerr=[[100 * (v - lo)], [100 * (hi - v)]],
                    fmt="none",
                    ecolor="black",
                    elinewidth=1.1,
                    capsize=5,
                )
                top = 100 * hi
                labels[j] += f"\n{len(ran)} episodes"
        ax.text(j, top + 1.5, f"{100 * v:.1f}", ha="center", va="bottom", fontsize=9)
    ax.set_xticks(range(len(conds)), labels, fontsize=8.5)
    ax.set_xlim(-0.6, len(conds) - 0.4)
    plots.percent_axis(ax)
    ax.set_ylim(0, 112)
    whisk = ", whiskers: 95 % Wilson interval" if episodes is not None else ""
    ax.set_title(f"{title}{whisk}", fontsize=9, loc="left", wrap=True)
    return plots.save_png(fig, path)


def episode_captions(condition: str, num_frames: int, video_every: int, num_steps: int, frame_success=None) -> list:
    """The caption of each frame of an evaluation video (`video.episode_frames`): the condition,
    the control step the frame shows ((f + 1) x video_every) of num_steps, and the success so
    far: "success" from the frame the task first succeeded, before it "not yet", on the last
    frame of an episode that never succeeded "failed" (frame_success: (F,) bool, None: unknown)."""
    label = CONDITION_LABELS.get(condition, condition)
    caps = []
    for f in range(num_frames):
        line = [(f"{label}  |  step {(f + 1) * video_every}/{num_steps}  |  ", "text")]
        if frame_success is None:
            pass
        elif frame_success[f]:
            line.append(("success", "good"))
        elif f == num_frames - 1:
            line.append(("failed", "bad"))
        else:
            line.append(("not yet", "dim"))
        caps.append([line])
    return caps


def save_episode_video(path: str, rgb: np.ndarray, saliency: np.ndarray, captions, fps: float = 10.0) -> str:
    """An H.264 mp4 (`video.write_mp4`) of (F, C, H, W, 3) uint8 frames: the cameras side by side,
    the (F, C, H, W) uint8 saliency overlaid in a colour map, `captions` above
    (`video.episode_frames`). Returns the path."""
    from rgbs_jax.video import episode_frames, write_mp4

    return str(write_mp4(path, episode_frames(rgb, saliency, captions), fps=fps))


def write_outputs(out_dir: str, loaded: ckpt.LoadedPolicy, res: EvalResult, extra: dict | None = None) -> dict:
    """results.json, results.md, success.png and videos/ in `out_dir`; returns the summary (with
    "table_md" and "paired_md": the paired tests of its conditions, `paired_tests`)."""
    os.makedirs(out_dir, exist_ok=True)
    cfg = loaded.config
    table = table_markdown(cfg, res.success, res.success_by_region)
    tests = paired_tests(res.episodes)
    summary = {
        "run": cfg.name,
        "task": cfg.task,
        "head": cfg.policy.head,
        "fusion": cfg.policy.fusion,
        "checkpoint": loaded.path,
        "step": loaded.step,
        "num_steps": res.num_steps,
        "states": res.states,
        "success": res.success,
        "success_by_region": res.success_by_region,
        "env_steps_per_s": res.env_steps_per_s,
        "compile_s": res.compile_s,
        "run_s": res.run_s,
        "saliency": dataclasses.asdict(cfg.saliency),
        "paired_tests": tests,
        **(extra or {}),
        "episodes": res.episodes,
    }
    ckpt.write_json_atomic(os.path.join(out_dir, "results.json"), summary)
    with open(os.path.join(out_dir, "results.md"), "w") as f:
        f.write(
            f"# {cfg.name}: success rate (%), step {loaded.step}, "
            f"{len(res.episodes)} episodes of {res.num_steps} steps\n\n{table}\n"
        )
        if tests:
            f.write(
                "\nPaired by state (same initial state and sampling noise; McNemar's exact test on the "
                "discordant states):\n\n" + paired_tests_markdown(tests) + "\n"
            )
    bar_chart_png(os.path.join(out_dir, "success.png"), res.success, f"{cfg.name} (step {loaded.step})", res.episodes)
    vdir = os.path.join(out_dir, "videos")
    every = res.video_every
    for c, (rgb, sal) in res.frames.items():
        os.makedirs(vdir, exist_ok=True)
        succ = res.frame_success.get(c)
        for i in range(rgb.shape[0]):
            caps = episode_captions(c, rgb.shape[1], every, res.num_steps, None if succ is None else succ[i])
            save_episode_video(os.path.join(vdir, f"{c}_{i}.mp4"), rgb[i], sal[i], caps, fps=20.0 / every)
    summary["table_md"] = table
    summary["paired_md"] = paired_tests_markdown(tests)
    summary["out_dir"] = out_dir
    return summary


def evaluate_run(
    run_dir: str,
    *,
    step: int | None = None,
    which: str = "latest",
    out_dir: str | None = None,
    saliency_mode: str | None = None,
    shift: Sequence[int] | None = None,
    **kw,
) -> dict:
    """Loads a run's checkpoint, evaluates it and writes the outputs; returns the summary
    (with "table_md"): `evaluate_runs([run_dir], ...)[0]`."""
    on_batch = kw.pop("on_batch", None)
    per_run = None if on_batch is None else (lambda lists: on_batch(lists[0]))
    return evaluate_runs(
        [run_dir],
        step=step,
        which=which,
        out_dirs=None if out_dir is None else [out_dir],
        saliency_mode=saliency_mode,
        shift=shift,
        on_batch=per_run,
        **kw,
    )[0]


def _run_dir_of(loaded: ckpt.LoadedPolicy) -> str:
    """The run directory of a loaded checkpoint (`<run>/checkpoints/<step>` -> `<run>`)."""
    return loaded.path.split(os.sep + ckpt.CHECKPOINT_DIR + os.sep)[0]


def _out_dirs(loadeds, out_dirs, saliency, request: EvalRequest, inference: InferenceSettings) -> list[str]:
    """Each run's output directory (made): `out_dirs`, else `<run>/<eval_dir_name>` (conditions
    named only where they are not the run's own)."""
    conds = request.conditions
    if conds is not None and tuple(conds) == tuple(loadeds[0].config.eval.conditions):
        conds = None  # the run's own conditions: its eval/ directory
    outs = []
    for k, loaded in enumerate(loadeds):
        out_dir = None if out_dirs is None else out_dirs[k]
        if out_dir is None:
            out_dir = os.path.join(
                _run_dir_of(loaded),
                eval_dir_name(saliency, request.random_shift, conds, inference.dtype, inference.inference_weights),
            )
        os.makedirs(out_dir, exist_ok=True)
        outs.append(out_dir)
    return outs


def evaluate_runs(
    run_dirs: Sequence[str],
    *,
    step: int | None = None,
    which: str = "latest",
    out_dirs: Sequence[str] | None = None,
    saliency_mode: str | None = None,
    shift: Sequence[int] | None = None,
    request: EvalRequest | None = None,
    inference: InferenceSettings | None = None,
    evaluator: Evaluator | None = None,
    progress: bool = True,
    on_batch=None,
    cache: dict | None = None,
    **options,
) -> list[dict]:
    """Loads each run's checkpoint, evaluates them together (`Evaluator.run`: one rollout for
    all, so the runs must be seeds of one config) and writes each run's outputs to its `eval/`
    directory (or `out_dirs`); returns the summaries (with "table_md"). `request`, `inference`,
    `evaluator`, `cache` and `options` as `evaluate_policies`'s; `saliency_mode` / `shift`
    re-render the env's saliency (a new evaluator's). After every batch the episodes finished so
    far are written (atomically) to `<out_dir>/results.partial.json`, removed once results.json is
    written."""
    run_dirs = list(run_dirs)
    if out_dirs is not None and len(out_dirs) != len(run_dirs):
        raise ValueError(f"out_dirs must name one directory per run ({len(run_dirs)}), got {len(out_dirs)}")
    env_kw, named_settings, named_request = split_options(options)
    request = _merged(request, named_request) or EvalRequest()
    inference = _merged(inference, named_settings)
    loadeds = [ckpt.load_policy(r, step=step, which=which) for r in run_dirs]
    sal = None
    if saliency_mode is not None or shift is not None:
        if "saliency" in env_kw:
            raise ValueError("pass saliency_mode / shift or saliency, not both")
        sal = dataclasses.replace(
            loadeds[0].config.saliency,
            **({"mode": saliency_mode} if saliency_mode else {}),
            **({"shift": tuple(int(s) for s in shift)} if shift is not None else {}),
        )
        env_kw["saliency"] = sal
    evaluator = _evaluator_for(loadeds, evaluator, cache, inference, env_kw)
    sal = evaluator.saliency
    outs = _out_dirs(loadeds, out_dirs, sal, request, evaluator.inference)
    partials = [os.path.join(d, PARTIAL_NAME) for d in outs]

    def write_partials(lists):
        for loaded, partial, episodes in zip(loadeds, partials, lists):
            ckpt.write_json_atomic(
                partial,
                {
                    "partial": True,
                    "run": loaded.config.name,
                    "task": loaded.config.task,
                    "checkpoint": loaded.path,
                    "step": loaded.step,
                    "states": request.states or loaded.config.eval.states,
                    "episodes_done": len(episodes),
                    "episodes": episodes,
                },
            )
        if on_batch is not None:
            on_batch(lists)

    for loaded in loadeds:
        print(f"evaluating {loaded.path} (step {loaded.step})")
    job = provenance.job_entry()  # this evaluation's command, commit, device and start time
    results = evaluator.run(loadeds, request, progress=progress, on_batch=write_partials)
    extra = {
        "saliency_override": None if sal is None else dataclasses.asdict(sal),
        "random_shift": int(request.random_shift),
        "inference": evaluator.inference_record,
    }
    if len(loadeds) > 1:
        extra["evaluated_with"] = [lp.path for lp in loadeds]
    extra["provenance"] = job
    return [
        _finish_run(loaded, res, out_dir, partial, extra)
        for loaded, res, out_dir, partial in zip(loadeds, results, outs, partials)
    ]


def _finish_run(loaded: ckpt.LoadedPolicy, res: EvalResult, out_dir: str, partial: str, extra: dict) -> dict:
    """One run's evaluation written (`write_outputs`, with `extra`), its job recorded in the run's
    provenance when out_dir is one of its eval*/ directories, the partial file removed, the
    tables printed; returns the summary."""
    summary = write_outputs(out_dir, loaded, res, dict(extra))
    run_dir = _run_dir_of(loaded)
    if os.path.dirname(os.path.abspath(out_dir)) == os.path.abspath(run_dir):  # <run>/eval*/
        provenance.record([run_dir], os.path.basename(os.path.abspath(out_dir)), extra["provenance"])
    if os.path.exists(partial):
        os.remove(partial)
    print(summary["table_md"])
    if summary["paired_md"]:
        print("paired by state (McNemar's exact test):\n" + summary["paired_md"])
    print(
        f"results in {out_dir} ({res.env_steps_per_s:.1f} env-steps/s; compiled in {res.compile_s:.1f} s, "
        f"ran in {res.run_s:.1f} s)"
    )
    return summary


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--run",
        required=True,
        nargs="+",
        help="run directory (runs/<name>) or a checkpoint step directory; several runs (seeds of one "
        "config) are evaluated together in one batched rollout",
    )
    p.add_argument("--checkpoint", type=int, help="step to evaluate (default: --which)")
    p.add_argument("--which", default="latest", choices=("latest", "best", "best_success"))
    p.add_argument(
        "--episodes",
        type=int,
        help="N of the selected evaluation states (default: config, else all "
        "of them): the first N of 'all', else N spread over the set",
    )
    p.add_argument(
        "--states",
        choices=EVAL_STATES,
        help="evaluation states: all, those inside the demonstration "
        "range, or the outer ring outside it (default: config's eval.states)",
    )
    p.add_argument("--worlds", type=int, help="worlds per compiled rollout (default: all, at most 256)")
    p.add_argument("--steps", type=int, help="control steps per episode (default: config, else the task's)")
    p.add_argument(
        "--conditions",
        nargs="+",
        choices=CONDITIONS,
        help="evaluation conditions (default: the run's eval.conditions, normal and occluded); others than "
        "the run's write <run>/eval_<conditions> (e.g. eval_occluded_after_touch: the occlusion mask from "
        "the first touch on)",
    )
    p.add_argument("--saliency-mode", choices=("force", "binary"), help="re-render saliency (Table 3)")
    p.add_argument("--shift", type=int, nargs=2, metavar=("DX", "DY"), help="saliency pixel shift (Table 4)")
    p.add_argument(
        "--random-shift",
        type=int,
        default=0,
        metavar="PX",
        help="shift each episode's saliency by PX pixels (of the run's image size) in a random direction, "
        "fixed within the episode (Table 4); output in <run>/eval_random_shift<PX>px",
    )
    p.add_argument("--sampler", choices=("ddpm", "ddim"))
    p.add_argument("--inference-steps", type=int)
    p.add_argument(
        "--dtype",
        choices=("float32", "bfloat16"),
        help="computation dtype of the networks (default: the run's); output in <run>/eval_<dtype>",
    )
    p.add_argument(
        "--int8-weights",
        dest="inference_weights",
        action="store_const",
        const="int8",
        help="the diffusion U-Net's kernels in int8 with per-output-channel scales (the exported "
        "artifact's --int8-weights); output in <run>/eval[_<dtype>]_int8",
    )
    p.add_argument("--videos", type=int, help="episodes per condition saved as mp4 videos")
    p.add_argument("--seed", type=int)
    p.add_argument(
        "--devices",
        type=int,
        help="shard the worlds over the first N local devices (default: all local GPUs, else one device)",
    )
    p.add_argument("--out", help="output directory (default <run>/eval; with several runs, <out>/<run name>)")
    a = p.parse_args(argv)
    devices = None
    if a.devices is not None:
        local = jax.local_devices()
        if not 1 <= a.devices <= len(local):
            print(
                f"error: --devices must be in [1, {len(local)}] (the local devices), got {a.devices}", file=sys.stderr
            )
            return 2
        devices = local[: a.devices]
    out_dirs = None
    if a.out is not None:
        out_dirs = (
            [a.out] if len(a.run) == 1 else [os.path.join(a.out, os.path.basename(os.path.normpath(r))) for r in a.run]
        )
        if len(set(out_dirs)) != len(out_dirs):
            print(
                f"error: --out with several runs writes <out>/<run directory name>, and these names repeat: {a.run}",
                file=sys.stderr,
            )
            return 2
    try:
        request = EvalRequest(
            conditions=a.conditions,
            states=a.states,
            episodes=a.episodes,
            steps=a.steps,
            seed=a.seed,
            videos=a.videos,
            random_shift=a.random_shift,
        )
        inference = InferenceSettings(
            sampler=a.sampler,
            num_inference_steps=a.inference_steps,
            dtype=a.dtype,
            inference_weights=a.inference_weights,
        )
        with provenance.cli_command("rgbs_jax.evaluate", argv):  # recorded with the results
            evaluate_runs(
                a.run,
                step=a.checkpoint,
                which=a.which,
                out_dirs=out_dirs,
                saliency_mode=a.saliency_mode,
                shift=a.shift,
                request=request,
                inference=inference,
                worlds=a.worlds,
                devices=devices,
            )
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
