"""Hand-built episodes of the touch-correcting pick_place expert's hand commands, and a tiny
dataset of them with the expert's per-frame `correction` flags (no simulation).

The hand moves the way `experts.script` moves it: each phase interpolates from the previous
phase's target with smoothstep((timer + 1) / duration), and a correction decided at the feel's
last step replaces that step by the first step of `reopen` (which starts from the feel pose). The
flags are the expert's: 1 from the decision until the accepting feel's last step, which is 0.
"""

from __future__ import annotations

import numpy as np

from envs.robot import constants as rc
from rgbs_jax.data.storage import DatasetSchema, DatasetWriter
from rgbs_jax.experts import pick_place as pp

NUM_CONTACTS = 12


def _s(x):
    return x * x * (3.0 - 2.0 * x)


def hand_episode(phases, start=pp.OPEN):
    """(T, 16) hand commands of `phases` [(target (16,), duration, cut)]: a cut phase is left at its
    last step (a correction decided there: the next phase starts from its target)."""
    out, frm = [], np.asarray(start, np.float64)
    for target, dur, cut in phases:
        target = np.asarray(target, np.float64)
        for t in range(dur - 1 if cut else dur):
            out.append(frm + _s((t + 1) / dur) * (target - frm))
        frm = target
    return np.asarray(out, np.float32)


def episode(corrections=1, feel=(9, 8, 10, 11), reopen=(10, 9, 12), seed=0):
    """(actions (T, 22), correction (T,) uint8, correct frames, accept frame, release midpoint)."""
    phases, correct = [(pp.OPEN, 4, False)], []
    t = 4
    for k in range(corrections):
        phases += [(pp.FEEL, feel[k], True), (pp.OPEN, reopen[k], False), (pp.OPEN, 6, False), (pp.OPEN, 5, False)]
        correct.append(t + feel[k] - 1)
        t += feel[k] - 1 + reopen[k] + 6 + 5
    phases += [(pp.FEEL, feel[corrections], False)]
    accept = t + feel[corrections] - 1
    phases += [
        (pp.CLOSED, 12, False),
        (pp.CLOSED, 4, False),
        (pp.CLOSED, 10, False),
        (pp.OPEN, 10, False),
        (pp.OPEN, 6, False),
    ]
    release_mid = accept + 1 + 12 + 4 + 10 + 4  # smoothstep(5 / 10) = 0.5: the feel pose, closing side
    hand = hand_episode(phases)
    rng = np.random.default_rng(seed)
    arm = np.cumsum(rng.normal(scale=0.01, size=(hand.shape[0], 6)), axis=0).astype(np.float32)
    corr = np.zeros(hand.shape[0], np.uint8)
    if correct:
        corr[correct[0] : accept] = 1
    return np.concatenate([arm, hand], axis=1), corr, correct, accept, release_mid


def write_decision_dataset(path, corrections=(1, 0, 2), image_size: int = 40, seed: int = 0):
    """A pick_place dataset (schema with the `correction` array) of one `episode(c)` per entry of
    `corrections`, random images / proprio / contacts (half the slots active); returns
    (path, [the `episode` tuples])."""
    schema = DatasetSchema(
        task="pick_place",
        camera_names=tuple(rc.CAMERA_NAMES),
        image_size=(image_size, image_size),
        num_contacts=NUM_CONTACTS,
        tactile_node_names=tuple(rc.TACTILE_NODE_NAMES),
        init_state_dim=2,
        extra_steps=("correction",),
    )
    rng = np.random.default_rng(seed)
    f, c = image_size * 1.2, (image_size - 1) / 2
    K = np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])
    built = []
    with DatasetWriter(path, schema, {"collector": "test", "expert": "touch"}) as w:
        for e, n in enumerate(corrections):
            ep = episode(corrections=n, seed=seed + e)
            actions, corr = ep[0], ep[1]
            T = actions.shape[0]
            mask = rng.random((T, NUM_CONTACTS)) < 0.5
            steps = {
                "rgb": rng.integers(0, 256, (T, 2, image_size, image_size, 3), dtype=np.uint8),
                "proprio": (actions + 0.01 * rng.normal(size=actions.shape)).astype(np.float32),
                "action": actions,
                "tactile": np.abs(rng.normal(size=(T, 44))).astype(np.float32),
                "contact_pos": rng.uniform(-0.2, 0.2, (T, NUM_CONTACTS, 3)).astype(np.float32),
                "contact_force": np.zeros((T, NUM_CONTACTS, 3), np.float32),
                "contact_mag": (np.abs(rng.normal(size=(T, NUM_CONTACTS))) * mask).astype(np.float32),
                "contact_mask": mask,
                "correction": corr,
            }
            meta = {
                "K": np.stack([K, K]),
                "R": np.stack([np.eye(3)] * 2),
                "t": np.array([[0, 0, 1.0], [0.05, 0, 1.0]]),
                "seed": 100 + e,
                "init_state": rng.normal(size=(2,)),
                "task": "pick_place",
            }
            w.append_episode(steps, meta)
            built.append(ep)
    return path, built
