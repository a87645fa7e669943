"""Decision frames and windows of `rgbs_jax.diagnostics`, on hand-built episodes.

The episodes are built the way `experts.script` moves the hand: each phase interpolates from the
previous phase's target with smoothstep((timer + 1) / duration), and a correction decided at the
feel's last step replaces that step by the first step of `reopen` (which starts from the feel
pose). The expected frames follow by counting; the stored `correction` flags are the expert's
(1 from the decision until the accepting feel's last step, which is 0).
"""

import sys
from pathlib import Path

import numpy as np
import pytest

from rgbs_jax import diagnostics as D
from rgbs_jax.experts import pick_place as pp

# the hand-built episodes live beside the training tests, which use them too (pytest's rootdir-less
# "prepend" import mode puts only this file's folder on sys.path)
sys.path.insert(0, str(Path(__file__).resolve().parent / "train"))
from rgbs_decision_testutil import episode  # noqa: E402

SPEC = D.decision_spec("pick_place")


def test_decisions_of_a_corrected_episode():
    actions, corr, correct, accept, release_mid = episode(corrections=2)
    np.testing.assert_allclose(actions[release_mid, 6:], pp.FEEL, atol=1e-6)  # the release passes it
    dec = D.episode_decisions(actions, SPEC)
    assert dec["correct"].tolist() == correct
    assert dec["accept"].tolist() == [accept] and dec["forced_accept"].size == 0
    D.check_against_correction(dec, corr)
    # the feel's rising end (one step short of the pose) is not a decision, nor is the release
    p = D.feel_closure(actions[:, 6:], SPEC)
    assert 0.9 < p[correct[0] - 1] < 1.0 and correct[0] - 1 not in dec["correct"]


def test_accepted_first_grasp_and_forced_accept():
    actions, corr, correct, accept, _ = episode(corrections=0)
    assert not corr.any() and correct == []
    dec = D.episode_decisions(actions, SPEC)
    assert dec["correct"].size == 0 and dec["accept"].tolist() == [accept]
    actions, corr, correct, accept, _ = episode(corrections=3)
    dec = D.episode_decisions(actions, SPEC)  # pick_place allows 3: the 4th feel is accepted regardless
    assert dec["correct"].tolist() == correct and dec["accept"].size == 0
    assert dec["forced_accept"].tolist() == [accept]
    D.check_against_correction(dec, corr)


def test_correction_flags_that_disagree_are_refused():
    actions, corr, correct, accept, _ = episode(corrections=1)
    dec = D.episode_decisions(actions, SPEC)
    late = corr.copy()
    late[correct[0]] = 0  # the onset one frame after the decision
    with pytest.raises(ValueError, match="episode 3: .*correction is 0 at correct decisions"):
        D.check_against_correction(dec, late, episode=3)
    never = np.zeros_like(corr)
    with pytest.raises(ValueError, match="correction is 0"):
        D.check_against_correction(dec, never)
    with pytest.raises(ValueError, match="correction ends"):
        D.check_against_correction(D.episode_decisions(episode(corrections=0)[0], SPEC), corr)
    # over a whole dataset, the episode is named by its index
    a0, c0 = episode(corrections=0)[:2]
    with pytest.raises(ValueError, match="episode 1:"):
        D.dataset_decisions(
            np.concatenate([a0, actions]), [len(a0), len(a0) + len(actions)], SPEC, np.concatenate([c0, late])
        )


def test_dataset_decisions_are_global_frames():
    (a0, c0, k0, acc0, _), (a1, c1, _, acc1, _) = episode(corrections=1), episode(corrections=0)
    ends = np.array([len(a0), len(a0) + len(a1)])
    dec = D.dataset_decisions(np.concatenate([a0, a1]), ends, SPEC, np.concatenate([c0, c1]))
    assert dec["correct"].tolist() == k0
    assert dec["accept"].tolist() == [acc0, len(a0) + acc1]


def test_decision_windows_by_hand():
    """Two episodes of 10 and 8 frames, T_o = 2, every window of diffusion_policy's sampler
    (horizon 5, pad_before 1, pad_after 3: current frames 0..9 and 10..17); decisions at global
    frames 6 and 10 (episode 1's first frame), before = 3: the windows whose current frame is 4..6
    in episode 0 and 10 in episode 1 (not 8, 9: episode 0's), less those whose observed frames
    hold no contact."""
    from rgbs_jax.data.loader import window_indices

    ends = np.array([10, 18])
    we, ws = window_indices(ends, horizon=5, pad_before=1, pad_after=3)
    starts, n_obs = np.array([0, 10]), 2
    assert sorted(set((ws + n_obs - 1).tolist())) == list(range(18))
    contact = np.ones(18, bool)
    ids = D.decision_windows(we, ws, starts, ends, n_obs, np.array([10, 6]), 3, contact)
    current = ws[ids] + n_obs - 1
    assert current.tolist() == [4, 5, 6, 10]
    assert (we[ids] == np.array([0, 0, 0, 1])).all()
    contact[[4, 5]] = False  # window of current 5 observes 4, 5: no contact; 4 observes 3, 4; 6: 5, 6
    ids = D.decision_windows(we, ws, starts, ends, n_obs, np.array([6, 10]), 3, contact)
    assert (ws[ids] + n_obs - 1).tolist() == [4, 6, 10]
    # the first window of episode 1 observes frame 10 twice (clipped to the episode, not frame 9)
    contact[:] = True
    contact[10] = False
    ids = D.decision_windows(we, ws, starts, ends, n_obs, np.array([11]), 3, contact)
    assert (ws[ids] + n_obs - 1).tolist() == [11]
    assert D.decision_windows(we, ws, starts, ends, n_obs, np.zeros(0, np.int64), 3, contact).size == 0
    with pytest.raises(ValueError, match="before must be a positive int"):
        D.decision_windows(we, ws, starts, ends, n_obs, np.array([6]), 0, contact)


def test_decision_gap_by_hand():
    """Episodes [0, 6) and [6, 12) of 1-D actions; decision frames 3 (correct) and 9 (accept);
    T_o = 1, horizon 2, before 2: the windows at current frames 3, 2 and 9, 8 read frames (3, 4),
    (2, 3) and (9, 10), (8, 9), clipped at the episode ends."""
    a = np.arange(12, dtype=np.float64)[:, None] ** 2
    gap = D.decision_gap(a, [0, 6], [6, 12], [3], [9], n_obs_steps=1, horizon=2, before=2)
    expect = np.mean(np.abs(np.array([[9, 16], [4, 9]]) - np.array([[81, 100], [64, 81]])))
    assert gap == pytest.approx(expect)
    # at an episode's last frame the window repeats it (not the next episode's first frame)
    gap = D.decision_gap(a, [0, 6], [6, 12], [5], [11], n_obs_steps=1, horizon=2, before=1)
    assert gap == pytest.approx(np.mean(np.abs(np.array([25, 25]) - np.array([121, 121]))))
    assert np.isnan(D.decision_gap(a, [0, 6], [6, 12], [], [9], 1, 2, 2))


def test_summarize_and_padded():
    m = {
        "window_mae": np.array([1.0, 2.0, 3.0, 4.0]),
        "window_mean_mae": np.array([2.0, 2, 2, 6]),
        "window_hold_mae": np.array([0.5, 0.5, 1.0, 1.0]),
        "window_effect": np.array([0.1, 0.2, 0.3, 0.4]),
        "window_contact": np.array([True, False, True, True]),
    }
    r = D.summarize(m, np.array([True, True, True, False]))
    assert r == {
        "windows": 3,
        "mae": 2.0,
        "mean_mae": 2.0,
        "hold_mae": pytest.approx(2 / 3),
        "contact_windows": 2,
        "touch_effect": pytest.approx(0.2),
    }
    assert D.summarize(m)["mae"] == 2.5
    ids, valid = D.padded(np.array([5, 7, 9]), 2)
    assert ids.tolist() == [5, 7, 9, 5] and valid.tolist() == [True, True, True, False]
    assert D.padded(np.array([5]), 4)[1].sum() == 1


def test_format_report_with_and_without_decisions():
    m = {"windows": 4, "mae": 0.1, "mean_mae": 0.5, "hold_mae": 0.2}
    res = {
        "run_dir": "/r",
        "step": 7,
        "head": "dp",
        "fusion": "rgbs",
        "before": 8,
        "splits": {
            "train": {
                "episodes": 3,
                "decisions": {"correct": 1, "accept": 2, "forced_accept": 0},
                "decision_gap": 0.25,
                "all": {**m, "touch_effect": 0.001, "contact_windows": 3},
                "decision_correct": {"windows": 0},
                "decision_accept": m,
            },
            "heldout": {"episodes": 1, "all": m},
        },
    }
    text = D.format_report(res)
    assert "1 correct, 2 accept, 0 forced accept" in text and "differ by 0.2500" in text
    assert "train    all                          4  0.1000  0.5000  0.2000    0.00100         3" in text
    assert "heldout: 1 episodes; no touch-expert decisions" in text
    assert "heldout  decision" not in text


def test_unknown_task_is_refused():
    with pytest.raises(ValueError, match="task 'cube_push' has no touch expert"):
        D.decision_spec("cube_push")
