"""The matplotlib figures (`rgbs_jax.plots`): valid PNGs (decoded by Pillow), drawn from the data.

Bars are checked by measurement: a bar's height in pixels of its condition's exact colour is
proportional to its rate, so a figure that ignored its data, or drew it to the wrong scale, fails.
"""

import csv
import os

import numpy as np
import pytest
from PIL import Image

from rgbs_jax import evaluate, metrics, plots
from rgbs_jax import tables as TB
from rgbs_jax.bench import precision
from rgbs_jax.config import CONDITION_COLORS


def _png(path) -> np.ndarray:
    with Image.open(path) as im:
        assert im.format == "PNG"
        im.verify()  # the PNG's chunks and CRCs
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _bar_heights(img: np.ndarray, colour) -> list[int]:
    """Heights (px) of the bars painted in exactly `colour`, left to right.

    The regions of that colour that stand on the common baseline (the legend's patch does not)
    are the bars; a bar cut in two by its whisker is one bar (same top, a gap of a few px)."""
    from scipy import ndimage

    labels, n = ndimage.label(np.all(img == np.asarray(colour, np.uint8), axis=-1))
    boxes = [(sl[0].start, sl[0].stop, sl[1].start, sl[1].stop) for sl in ndimage.find_objects(labels)]
    if not boxes:
        return []
    bottoms = [b[1] for b in boxes]
    base = max(set(bottoms), key=lambda v: (bottoms.count(v), v))
    bars = sorted((left, right, top) for top, bottom, left, right in boxes if abs(bottom - base) <= 1)
    merged = []
    for left, right, top in bars:
        if merged and left - merged[-1][1] <= 4 and abs(top - merged[-1][2]) <= 1:
            merged[-1][1] = right
        else:
            merged.append([left, right, top])
    return [base - top for _, _, top in merged]


def _episodes(rates: dict, n: int) -> list[dict]:
    return [{"condition": c, "index": i, "success": i < round(r * n)} for c, r in rates.items() for i in range(n)]


def test_success_bars_scale_with_the_rates(tmp_path):
    rates = {"normal": 0.8, "occluded": 0.4}
    p = evaluate.bar_chart_png(str(tmp_path / "a.png"), rates, "run (step 10)", _episodes(rates, 20))
    img = _png(p)
    (hn,), (ho,) = (_bar_heights(img, CONDITION_COLORS[c]) for c in rates)
    assert ho > 20 and hn / ho == pytest.approx(2.0, rel=0.04)
    rates_b = {"normal": 0.4, "occluded": 0.4}
    img_b = _png(evaluate.bar_chart_png(str(tmp_path / "b.png"), rates_b, "run (step 10)", _episodes(rates_b, 20)))
    assert _bar_heights(img_b, CONDITION_COLORS["normal"])[0] == pytest.approx(ho, abs=1)
    # the whiskers come from the episode count: fewer episodes, another picture
    img_c = _png(evaluate.bar_chart_png(str(tmp_path / "c.png"), rates, "run (step 10)", _episodes(rates, 5)))
    assert img_c.shape == img.shape and not np.array_equal(img_c, img)
    _png(evaluate.bar_chart_png(str(tmp_path / "d.png"), {"normal": 0.5, "occluded": None}, "t"))  # "not run"


def _write_metrics(run_dir, loss_scale: float):
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "metrics.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, ["step", "train/loss_mean", "val/open_loop_mae_train", "eval/success_normal"])
        w.writeheader()
        for s in range(10, 210, 10):
            w.writerow(
                {
                    "step": s,
                    "train/loss_mean": loss_scale / s,
                    "val/open_loop_mae_train": 0.5 / (1 + s / 50) if s % 50 == 0 else "",
                    "eval/success_normal": min(1.0, s / 200) if s % 100 == 0 else "",
                }
            )


def test_learning_curves_are_drawn_from_metrics_csv(tmp_path):
    _write_metrics(tmp_path / "a", 1.0)
    _write_metrics(tmp_path / "b", 1.0)
    _write_metrics(tmp_path / "c", 3.0)
    imgs = [_png(metrics.plot_curves(str(tmp_path / r))) for r in "abc"]
    assert os.path.basename(metrics.plot_curves(str(tmp_path / "a"))) == "curves.png"
    np.testing.assert_array_equal(imgs[0], imgs[1])  # the same data, the same picture
    assert not np.array_equal(imgs[0], imgs[2])
    # three panels (loss, open-loop error, success): taller than one panel
    one = metrics.plot_panels(
        metrics.read_metrics(str(tmp_path / "a")), metrics.CURVE_PANELS[:1], str(tmp_path / "one.png")
    )
    assert imgs[0].shape[0] > 2 * _png(one).shape[0]
    assert metrics.plot_panels([], metrics.CURVE_PANELS, str(tmp_path / "none.png")) is None
    assert not (tmp_path / "none.png").exists()


def test_precision_plot(tmp_path):
    curves = {
        (d, s): {k: (1.0 + 0.1 * s) / k for k in range(5, 25, 5)} for d in ("float32", "bfloat16") for s in (0, 1)
    }
    img = _png(precision.plot(curves, str(tmp_path / "p.png")))
    curves[("bfloat16", 1)] = {k: 5.0 / k for k in range(5, 25, 5)}
    assert not np.array_equal(img, _png(precision.plot(curves, str(tmp_path / "q.png"))))


def _cell_result(cell, rates_per_seed, n=40):
    runs = [
        (
            s,
            f"run{s}",
            {
                "episodes": [
                    {"condition": c, "index": i, "success": i < round(r * n)}
                    for c, r in rates.items()
                    for i in range(n)
                ]
            },
        )
        for s, rates in enumerate(rates_per_seed)
    ]
    return TB.CellResult(cell, runs, 64)


def test_table_bars_are_the_seed_means(tmp_path):
    vision, rgbs = TB.table_cells("table1", fusions=["vision", "rgbs"])
    results = [
        _cell_result(vision, [{"normal": 0.3, "occluded": 0.1}, {"normal": 0.5, "occluded": 0.1}]),
        _cell_result(rgbs, [{"normal": 0.8, "occluded": 0.6}] * 3),
        TB.CellResult(TB.table_cells("table1", fusions=["film"])[0], [(0, "x", None)], 64),
    ]  # not run
    img = _png(TB.grouped_bars_png(str(tmp_path / "t.png"), results, "Table 1, preset test"))
    normal = _bar_heights(img, CONDITION_COLORS["normal"])
    occluded = _bar_heights(img, CONDITION_COLORS["occluded"])
    assert len(normal) == 2 and len(occluded) == 2  # the cell that did not run has no bars
    assert normal[1] / normal[0] == pytest.approx(0.8 / 0.4, rel=0.04)
    assert occluded[1] / occluded[0] == pytest.approx(6.0, rel=0.1)


def test_save_png_is_atomic_and_leaves_no_temp(tmp_path):
    fig, axes = plots.figure(2, 2)
    axes[0, 0].plot([0, 1], [0, 1])
    path = plots.save_png(fig, tmp_path / "x.png")
    _png(path)
    assert os.listdir(tmp_path) == ["x.png"]
