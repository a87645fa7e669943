"""Open-loop diagnostics of a policy during training: the action error on fixed training and
held-out windows against the mean-action baseline, the touch effect (how much the actions depend
on touch, on contact windows and on the touch expert's decision windows) and the live encoder units.
`make_open_loop_error` is the jitted measurement, `OpenLoop` the per-run object the training loop
calls for its `val/*` metrics."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from rgbs_jax import diagnostics
from rgbs_jax.config import TrainConfig
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.models.fusion import REQUIRED_KEYS, alive_units, encode_with_image_features
from rgbs_jax.policy import Policy
from rgbs_jax.training.batch import batch_from_windows
from rgbs_jax.training.step import replicate


def open_loop_window_ids(dd, n: int, seed: int) -> np.ndarray:
    """`n` fixed window indices of `dd` (a seeded choice; all windows, repeated, if fewer)."""
    total = dd.num_windows
    rng = np.random.default_rng(seed)
    if total >= n:
        return np.sort(rng.choice(total, n, replace=False)).astype(np.int32)
    return np.resize(np.arange(total, dtype=np.int32), n)


def mean_action(dd, normalizer) -> jax.Array:
    """(action_dim,) mean of the normalized actions over the frames of `dd` (the trivial
    predictor the open-loop error is compared with)."""
    return jnp.mean(normalizer.normalize("action", dd.data["action"]), axis=0)


def reads_touch(fusion: str) -> bool:
    """Whether the policy of `fusion` sees touch: the saliency maps (RGB-S variants, and the RGB
    overlay, drawn from them) or the tactile vector (concat, FiLM, cross-attention, CLIP)."""
    return fusion == "rgb_overlay" or bool({"saliency", "tactile"} & set(REQUIRED_KEYS[fusion]))


def remove_touch(raw: dict, normalizer) -> dict:
    """A `gather_windows` result as the sensors would have read it without any contact: no
    dense contacts (so all-zero saliency maps) and the tactile vector of zero readings
    (normalized like the rest when `normalizer` holds tactile statistics)."""
    o = dict(raw["obs"])
    o["contact_mask"] = jnp.zeros_like(o["contact_mask"])
    o["contact_mag"] = jnp.zeros_like(o["contact_mag"])
    if "contact_force" in o:
        o["contact_force"] = jnp.zeros_like(o["contact_force"])
    zero = jnp.zeros_like(o["tactile"])
    if normalizer is not None and "tactile" in normalizer.stats:
        zero = normalizer.normalize("tactile", zero)
    o["tactile"] = zero
    return {**raw, "obs": o}


def make_open_loop_error(cfg: TrainConfig) -> Callable:
    """The jitted open-loop error (variables, dd, normalizer, window_ids, mean, rng) -> metrics.

    Samples the full action window of each window's observations with the policy's sampler (the
    evaluation sampler of the config for DP) and compares it with the demonstration's, in
    normalized units over all positions and dimensions: {"mae", "mse", "mean_mae", "mean_mse",
    "hold_mae", "hold_mse"}, "mean_*" for the predictor that always outputs the dataset's mean
    action and "hold_*" for the one that repeats the last executed action (the action of frame
    t - 1, t the current frame; the episode's first action at its first frame) over the window.
    This is diffusion_policy's `train_action_mse_error`, plus the baselines that say whether it is
    small. Per window (B,) also "window_mae", "window_mean_mae", "window_hold_mae" and, for a
    policy that reads touch, "window_effect" and "window_contact" (`diagnostics.summarize` takes
    means over any subset of the windows, e.g. the decision windows).

    For a fusion that reads touch (`reads_touch`) also "touch_effect": how much the policy's
    actions depend on touch, the mean |a - a_without_touch| (normalized units, the same sampling
    key) over the windows whose observed frames have a contact, "contact_windows" of them; the
    same windows with touch removed (`remove_touch`) give a_without_touch. Zero at
    initialization for RGB-S (its saliency weights start at zero) and for as long as the policy
    does not use its touch input.
    It costs a second sampling pass over the same windows.

    For a fusion with an image encoder (all but ``clip``) also "alive_units" of "units": the
    visual encoders' output units that are positive for at least one of the windows' images
    (`fusion.alive_units`). A ReLU unit at 0 for every image is dead and stays so (no gradient);
    a policy with none left is blind, and its touch effect through RGB-S is exactly 0.
    """
    sampling = Policy(cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps))
    touch = reads_touch(cfg.policy.fusion)

    def fn(variables, dd, normalizer, ids, mean, rng):
        raw = gather_windows(dd, ids, normalizer)
        batch = batch_from_windows(raw, cfg, rng, train=False)
        # predict_full_chunk = encode + sample_from_condition; encoded here once with the image
        # encoders' features for the live-unit count
        g, features = encode_with_image_features(sampling.fusion, variables["fusion"], batch["obs"])
        pred = sampling.sample_from_condition(variables, g, batch["obs"]["proprio"], rng)
        start = dd.episode_start[raw["episode"]]
        prev = dd.data["action"][jnp.maximum(start + raw["step"] - 1, start)]  # (B, 22) frame t - 1
        if normalizer is not None and "action" in normalizer.stats:
            prev = normalizer.normalize("action", prev)
        err, base, hold = pred - batch["action"], mean - batch["action"], prev[:, None] - batch["action"]
        per_window = lambda x: jnp.mean(x, axis=tuple(range(1, x.ndim)))  # noqa: E731
        out = {
            "mae": jnp.mean(jnp.abs(err)),
            "mse": jnp.mean(err**2),
            "mean_mae": jnp.mean(jnp.abs(base)),
            "mean_mse": jnp.mean(base**2),
            "hold_mae": jnp.mean(jnp.abs(hold)),
            "hold_mse": jnp.mean(hold**2),
            "window_mae": per_window(jnp.abs(err)),
            "window_mean_mae": per_window(jnp.abs(base)),
            "window_hold_mae": per_window(jnp.abs(hold)),
        }
        alive, units = alive_units(features)
        if units:
            out["alive_units"], out["units"] = alive, jnp.asarray(units)
        if touch:
            bare = batch_from_windows(remove_touch(raw, normalizer), cfg, rng, train=False)
            effect = jnp.mean(
                jnp.abs(pred - sampling.predict_full_chunk(variables, bare["obs"], rng)),
                axis=tuple(range(1, pred.ndim)),
            )
            contact = jnp.any(raw["obs"]["contact_mask"].reshape(pred.shape[0], -1), axis=1)
            n = jnp.sum(contact)
            out["touch_effect"] = jnp.sum(jnp.where(contact, effect, 0.0)) / jnp.maximum(n, 1)
            out["contact_windows"] = n
            out["window_effect"], out["window_contact"] = effect, contact
        return out

    return jax.jit(fn)


class OpenLoop:
    """Open-loop action error of the EMA weights on fixed training and held-out windows
    (`make_open_loop_error`), built and compiled once per run; calling it returns the `val/*`
    metrics: open_loop_mae_{train,heldout}, open_loop_mse_..., mean_action_mae_... and
    hold_action_mae_... (the baselines) and, for a policy that reads touch, touch_effect_... (on
    windows with a contact; left out when the split has none); encoder_alive_units_... of
    encoder_units for a fusion with an image encoder.

    When the dataset holds the touch expert's "correction" array, also the same on the decision
    windows (`diagnostics.dd_decision_windows`: the n_action_steps windows up to each frame at
    which the expert accepted or corrected a grasp from touch, with a contact), up to
    open_loop_windows of them per split in one more batch: for each of decision_correct and
    decision_accept, open_loop_mae_<set>_..., hold_action_mae_<set>_..., <set>_windows_... and
    touch_effect_<set>_... (left out where the split has none)."""

    def __init__(self, cfg: TrainConfig, dd, heldout, normalizer, mesh: Mesh):
        self.fn = make_open_loop_error(cfg)
        n, seed = cfg.train.open_loop_windows, cfg.train.seed
        self.splits = {"train": dd} if heldout is None else {"train": dd, "heldout": replicate(heldout, mesh)}
        self.ids = {
            k: replicate(jnp.asarray(open_loop_window_ids(d, n, seed + j)), mesh)
            for j, (k, d) in enumerate(self.splits.items())
        }
        self.decisions = {}  # split -> (ids (n,), {set: (n,) bool}): `diagnostics.decision_batch`
        if "correction" in dd.data and cfg.task in diagnostics.DECISION_SPECS:
            spec = diagnostics.decision_spec(cfg.task)
            for j, (k, d) in enumerate(self.splits.items()):
                ids, masks = diagnostics.decision_batch(d, spec, n, seed + j)
                if masks is not None:
                    self.decisions[k] = (replicate(jnp.asarray(ids), mesh), masks)
        self.mean = replicate(mean_action(dd, normalizer), mesh)  # the training set's mean action
        self.normalizer = normalizer
        self.rng = replicate(jax.random.PRNGKey(seed + 7), mesh)

    def __call__(self, variables) -> dict:
        out = {}
        for split, d in self.splits.items():
            m = jax.device_get(self.fn(variables, d, self.normalizer, self.ids[split], self.mean, self.rng))
            out[f"val/open_loop_mae_{split}"] = float(m["mae"])
            out[f"val/open_loop_mse_{split}"] = float(m["mse"])
            out[f"val/mean_action_mae_{split}"] = float(m["mean_mae"])
            out[f"val/mean_action_mse_{split}"] = float(m["mean_mse"])
            out[f"val/hold_action_mae_{split}"] = float(m["hold_mae"])
            if "alive_units" in m:
                out[f"val/encoder_alive_units_{split}"] = float(m["alive_units"])
                out["val/encoder_units"] = float(m["units"])
            if "touch_effect" in m and int(m["contact_windows"]) > 0:
                out[f"val/touch_effect_{split}"] = float(m["touch_effect"])
            if split in self.decisions:
                ids, masks = self.decisions[split]
                m = jax.device_get(self.fn(variables, d, self.normalizer, ids, self.mean, self.rng))
                for name, mask in masks.items():
                    r = diagnostics.summarize(m, mask)
                    if r["windows"]:
                        out[f"val/decision_{name}_windows_{split}"] = float(r["windows"])
                        out[f"val/open_loop_mae_decision_{name}_{split}"] = r["mae"]
                        out[f"val/hold_action_mae_decision_{name}_{split}"] = r["hold_mae"]
                        if r.get("contact_windows"):
                            out[f"val/touch_effect_decision_{name}_{split}"] = r["touch_effect"]
        return out


def open_loop_postfix(ol: dict) -> dict:
    """Progress-bar fields: open-loop MAE / mean-action MAE per split, live encoder units."""
    out = {}
    for split, short in (("train", "ol"), ("heldout", "ol_val")):
        if f"val/open_loop_mae_{split}" in ol:
            out[short] = f"{ol[f'val/open_loop_mae_{split}']:.3f}/{ol[f'val/mean_action_mae_{split}']:.3f}"
    if "val/encoder_alive_units_train" in ol:
        out["alive"] = f"{ol['val/encoder_alive_units_train']:.0f}/{ol['val/encoder_units']:.0f}"
    return out
