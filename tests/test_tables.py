"""`python -m rgbs_jax.tables`: cells and their configs, the tables written from runs on disk (mean,
intervals, per-seed Wilson, the paper's numbers, "not run"), per-run JSON and the picture."""

import json
import os

import numpy as np
import pytest
from PIL import Image

from rgbs_jax import stats
from rgbs_jax import tables as TB


def test_cells_and_configs(tmp_path):
    t1 = TB.table_cells("table1")
    assert [c.fusion for c in t1] == list(TB.TABLE1_FUSIONS) and t1[-1].paper == (78.5, 39.7)
    assert len(TB.table_cells("table1", ["pick_place", "cube_push", "rotate_cross"], ["dp", "act", "bc_mlp"])) == 54
    t3 = {c.label: c for c in TB.table_cells("table3")}
    binary = TB.cell_config(t3["Binary RGB-S"], "gpu", str(tmp_path))
    force = TB.cell_config(t3["Ours (Force-aware RGB-S)"], "gpu", str(tmp_path))
    assert binary.saliency.mode == "binary" and force.saliency.mode == "force"
    assert binary.name == "pick_place_dp_rgbs_binary_gpu" and force.name == "pick_place_dp_rgbs_gpu"
    assert TB.cell_config(t3["RGB Overlay"], "gpu").policy.fusion == "rgb_overlay"
    # Table 4: the paper's px at 224, scaled to the run's image size; the 0 px cell is the plain eval
    t4 = TB.table_cells("table4")
    assert [c.shift_px(96) for c in t4] == [0, 11, 21, 43] and t4[0].eval_dir(96) == "eval"
    assert t4[2].eval_dir(96) == "eval_random_shift21px"
    assert [c.fusion for c in TB.table_cells("table5")] == ["rgbs_late", "rgbs_mid", "rgbs"]
    with pytest.raises(ValueError, match="table must be one of"):
        TB.table_cells("table2")


def _fake_run(run_dir, steps, outcomes, eval_dir="eval"):
    """A run directory holding only a finished evaluation with these (normal, occluded) outcomes."""
    os.makedirs(os.path.join(run_dir, eval_dir))
    eps = [
        {"condition": c, "index": i, "success": bool(v)}
        for c, vals in zip(("normal", "occluded"), outcomes)
        for i, v in enumerate(vals)
    ]
    with open(os.path.join(run_dir, eval_dir, "results.json"), "w") as f:
        json.dump({"step": steps, "episodes": eps}, f)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump({"name": os.path.basename(run_dir)}, f)


def test_report_from_runs_on_disk(tmp_path, capsys):
    runs, out = tmp_path / "runs", tmp_path / "results"
    cells = TB.table_cells("table1", fusions=["vision", "rgbs"])
    cfg_rgbs = TB.cell_config(cells[1], "cpu", str(runs))
    steps = cfg_rgbs.train.steps
    rng = np.random.default_rng(0)
    normal = [rng.random(8) < p for p in (0.9, 0.7, 0.8)]
    occl = [rng.random(8) < p for p in (0.5, 0.2, 0.4)]
    for s in range(3):  # seed 2 imported earlier: found in <out>/runs/
        where = out / "runs" if s == 2 else runs
        _fake_run(where / f"{cfg_rgbs.name}_seed{s}", steps, (normal[s], occl[s]))
    _fake_run(runs / f"{cfg_rgbs.name}_seed9", steps - 1, (normal[0], occl[0]))  # unfinished: ignored
    assert (
        TB.main(
            [
                "table1",
                "--fusions",
                "vision",
                "rgbs",
                "--preset",
                "cpu",
                "--runs-dir",
                str(runs),
                "--out",
                str(out),
                "--report-only",
            ]
        )
        == 0
    )
    assert not (out / "table1.md").exists()  # a CPU-preset table never overwrites the GPU one
    md = (out / "cpu" / "table1.md").read_text()
    rates = [o.mean() for o in normal]
    lo, hi = stats.t_interval(rates)
    assert f"| DP | Ours (RGB-S) | {100 * np.mean(rates):.1f} (78.5) |" in md
    assert "| DP | Vision-Only | not run (71.9) | not run (7.4) |" in md
    w = stats.wilson_interval(int(normal[1].sum()), 8)
    assert f"s1: {100 * rates[1]:.1f} [{100 * w[0]:.1f}, {100 * w[1]:.1f}]" in md
    assert f"[{100 * lo:.1f}, {100 * hi:.1f}]" in md
    files = sorted(os.listdir(out / "cpu" / "table1"))
    assert files == [f"{cfg_rgbs.name}_seed{s}.json" for s in range(3)]
    rec = json.loads((out / "cpu" / "table1" / files[0]).read_text())
    assert rec["seed"] == 0 and rec["cell"]["fusion"] == "rgbs" and len(rec["results"]["episodes"]) == 16
    assert rec["config"]["name"] == f"{cfg_rgbs.name}_seed0"
    with Image.open(out / "cpu" / "table1.png") as im:  # matplotlib's grouped bars (tests/test_plots.py)
        assert im.format == "PNG" and im.size[1] == 440
    assert json.loads((out / "cpu" / "table1" / files[2]).read_text())["run_dir"] == str(
        out / "runs" / f"{cfg_rgbs.name}_seed2"
    )


def test_occluded_after_touch_column_from_its_own_evaluation(tmp_path):
    """--conditions ... occluded_after_touch: a third column read from each run's
    eval_occluded_after_touch/ (not from eval/), "not run" for seeds without it; no paper number."""
    runs, out = tmp_path / "runs", tmp_path / "results"
    cell = TB.table_cells("table1", fusions=["rgbs"])[0]
    cfg = TB.cell_config(cell, "cpu", str(runs))
    steps = cfg.train.steps
    assert cell.eval_dir(64, ("occluded_after_touch",)) == "eval_occluded_after_touch"
    assert TB.extra_conditions(cfg, ["normal", "occluded", "occluded_after_touch"]) == ("occluded_after_touch",)
    after = [np.array([1, 1, 0, 1], bool), np.array([1, 0, 0, 0], bool)]
    for s in range(2):
        d = runs / f"{cfg.name}_seed{s}"
        _fake_run(d, steps, (np.ones(4, bool), np.zeros(4, bool)))
        os.makedirs(d / "eval_occluded_after_touch")
        eps = [{"condition": "occluded_after_touch", "index": i, "success": bool(v)} for i, v in enumerate(after[s])]
        (d / "eval_occluded_after_touch" / "results.json").write_text(
            json.dumps({"step": steps, "episodes": eps, "success": {"occluded_after_touch": float(after[s].mean())}})
        )
    _fake_run(runs / f"{cfg.name}_seed2", steps, (np.ones(4, bool), np.zeros(4, bool)))  # no after-touch eval
    args = [
        "table1",
        "--fusions",
        "rgbs",
        "--preset",
        "cpu",
        "--runs-dir",
        str(runs),
        "--out",
        str(out),
        "--report-only",
        "--conditions",
        "normal",
        "occluded",
        "occluded_after_touch",
    ]
    assert TB.main(args) == 0
    md = (out / "cpu" / "table1.md").read_text()
    assert "| Policy | Variant | pick_place Normal | pick_place Occluded | pick_place Occluded after touch |" in md
    mean = 100 * np.mean([a.mean() for a in after])
    assert f"| DP | Ours (RGB-S) | 100.0 (78.5) | 0.0 (39.7) | {mean:.1f} |" in md
    row = next(x for x in md.splitlines() if "| occluded_after_touch |" in x)
    assert "s0: 75.0" in row and "s1: 25.0" in row and "1 seed(s) not run" in row and row.endswith("| 4 | - |")
    rec = json.loads((out / "cpu" / "table1" / f"{cfg.name}_seed0.json").read_text())
    assert sorted({e["condition"] for e in rec["results"]["episodes"]}) == [
        "normal",
        "occluded",
        "occluded_after_touch",
    ]
    # the paper's number goes with its condition, wherever that column is
    assert TB.main(args[:-3] + ["occluded_after_touch", "occluded"]) == 0
    assert f"| DP | Ours (RGB-S) | {mean:.1f} | 0.0 (39.7) |" in (out / "cpu" / "table1.md").read_text()
    # without the option the table is the paper's two columns, and eval/ alone is read
    assert TB.main(args[:-4]) == 0
    assert "after touch" not in (out / "cpu" / "table1.md").read_text()


def _write_eval(run_dir, eval_dir, steps, by_condition):
    """<run>/<eval_dir>/results.json with these {condition: outcomes} episodes (state i: index i)."""
    os.makedirs(os.path.join(run_dir, eval_dir), exist_ok=True)
    eps = [
        {"condition": c, "index": i, "success": bool(v)} for c, vals in by_condition.items() for i, v in enumerate(vals)
    ]
    with open(os.path.join(run_dir, eval_dir, "results.json"), "w") as f:
        json.dump(
            {"step": steps, "episodes": eps, "success": {c: float(np.mean(v)) for c, v in by_condition.items()}}, f
        )


def test_occluded_no_touch_column_and_paired_tests(tmp_path, capsys):
    """Table 1's default conditions add "occluded_no_touch" (read from eval_occluded_no_touch/), and
    the table ends with McNemar's exact tests paired by (seed, state): RGB-S occluded against
    RGB-S occluded_no_touch, and RGB-S against each other fusion per condition; p against
    scipy.stats.binomtest on the discordant counts counted here."""
    from scipy.stats import binomtest

    runs, out = tmp_path / "runs", tmp_path / "results"
    assert TB.TABLE_CONDITIONS["table1"] == ("normal", "occluded", "occluded_no_touch")
    cells = TB.table_cells("table1", fusions=["vision", "rgbs"])
    rng = np.random.default_rng(4)
    outcome = {}
    for cell in cells:
        cfg = TB.cell_config(cell, "cpu", str(runs))
        for s in range(2):
            o = {c: rng.random(10) < p for c, p in (("normal", 0.8), ("occluded", 0.6), ("occluded_no_touch", 0.2))}
            outcome[(cell.fusion, s)] = o
            d = runs / f"{cfg.name}_seed{s}"
            _fake_run(d, cfg.train.steps, (o["normal"], o["occluded"]))
            _write_eval(d, "eval_occluded_no_touch", cfg.train.steps, {"occluded_no_touch": o["occluded_no_touch"]})
    assert (
        TB.main(
            [
                "table1",
                "--fusions",
                "vision",
                "rgbs",
                "--seeds",
                "0",
                "1",
                "--preset",
                "cpu",
                "--runs-dir",
                str(runs),
                "--out",
                str(out),
                "--report-only",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    md = (out / "cpu" / "table1.md").read_text()
    assert "| Policy | Variant | pick_place Normal | pick_place Occluded | pick_place Occluded, no touch |" in md
    nt = 100 * np.mean([outcome[("rgbs", s)]["occluded_no_touch"].mean() for s in range(2)])
    assert f"(39.7) | {nt:.1f} |" in md
    assert "## Paired tests" in md and "## Paired tests" in printed

    def expected(fa, ca, fb, cb):
        a = np.concatenate([outcome[(fa, s)][ca] for s in range(2)])
        b = np.concatenate([outcome[(fb, s)][cb] for s in range(2)])
        k, n = int(np.sum(a & ~b)), int(np.sum(a != b))
        p = 1.0 if n == 0 else binomtest(k, n, 0.5).pvalue
        return f"| 20 | {k} | {n - k} | {100 * (a.mean() - b.mean()):+.1f} | {p:.3g} |"

    lines = md.split("## Paired tests")[1].splitlines()
    row = lambda a, b: next(x for x in lines if f"| {a} | {b} |" in x)  # noqa: E731
    assert row("Ours (RGB-S) occluded", "Ours (RGB-S) occluded_no_touch").endswith(
        expected("rgbs", "occluded", "rgbs", "occluded_no_touch")
    )
    assert row("Vision-Only occluded", "Vision-Only occluded_no_touch").endswith(
        expected("vision", "occluded", "vision", "occluded_no_touch")
    )
    for c in ("normal", "occluded", "occluded_no_touch"):
        assert row(f"Ours (RGB-S) {c}", f"Vision-Only {c}").endswith(expected("rgbs", c, "vision", c))
    assert not any("| Vision-Only normal | Ours" in x for x in lines)  # RGB-S is the reference
    # the paper's two conditions only: no no-touch column, RGB-S against vision-only per condition
    assert (
        TB.main(
            [
                "table1",
                "--fusions",
                "vision",
                "rgbs",
                "--seeds",
                "0",
                "1",
                "--preset",
                "cpu",
                "--runs-dir",
                str(runs),
                "--out",
                str(out),
                "--report-only",
                "--conditions",
                "normal",
                "occluded",
            ]
        )
        == 0
    )
    md2 = (out / "cpu" / "table1.md").read_text()
    assert "no touch" not in md2 and "occluded_no_touch" not in md2
    assert "| Ours (RGB-S) occluded | Vision-Only occluded |" in md2
    # Table 4 compares each shift with 0 px (the reference RGB-S) per condition
    ref = next(
        r
        for r in [TB.collect(c, TB.cell_config(c, "cpu", str(runs)), [0, 1]) for c in cells]
        if r.cell.fusion == "rgbs"
    )
    t4 = TB.table_cells("table4")
    assert TB.reference_cell([ref], t4[1]) is ref  # a shifted cell's reference: the unshifted RGB-S
    assert TB.reference_cell([ref], ref.cell) is None


def test_job_does_not_retrain_runs_finished_elsewhere(tmp_path, capsys):
    """A table job (not --report-only) with every seed of its cell imported into <out>/runs/
    trains nothing; the imported runs have no checkpoints, so a condition beyond their own reads
    "not run" instead of failing to load them."""
    runs, out = tmp_path / "runs", tmp_path / "results"
    cell = TB.table_cells("table1", fusions=["rgbs"])[0]
    cfg = TB.cell_config(cell, "cpu", str(runs))
    for s in range(2):
        _fake_run(out / "runs" / f"{cfg.name}_seed{s}", cfg.train.steps, (np.ones(4, bool), np.zeros(4, bool)))
    assert (
        TB.main(
            [
                "table1",
                "--fusions",
                "rgbs",
                "--seeds",
                "0",
                "1",
                "--preset",
                "cpu",
                "--runs-dir",
                str(runs),
                "--out",
                str(out),
                "--no-progress",
                "--conditions",
                "normal",
                "occluded",
                "occluded_after_touch",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "seed(s) [0, 1] finished in" in printed and "not trained again" in printed and "training " not in printed
    assert not runs.exists() or not any(runs.iterdir())
    md = (out / "cpu" / "table1.md").read_text()
    assert "| DP | Ours (RGB-S) | 100.0 (78.5) | 0.0 (39.7) | not run |" in md


def test_bad_arguments(capsys):
    assert TB.main(["table1", "--heads", "gpt", "--report-only"]) == 2
    assert "--heads" in capsys.readouterr().err
    assert TB.main(["table1", "--seeds", "1", "1", "--report-only", "--preset", "cpu"]) == 2
    assert "distinct" in capsys.readouterr().err
    assert TB.main(["table1", "--set", "train.steps=-1", "--report-only", "--preset", "cpu"]) == 2
    assert "train.steps" in capsys.readouterr().err


def test_import_a_run_trained_elsewhere(tmp_path):
    """A run made by hand (`python -m rgbs_jax.train --preset cpu --set train.seed=1 --name x`)
    becomes seed 1 of its cell when its config is the cell's; any other config is refused."""
    from rgbs_jax import train as T

    cells = TB.table_cells("table1", fusions=["vision", "rgbs"])
    cfg = T.seed_configs(TB.cell_config(cells[0], "cpu"), [1])[0]
    src = tmp_path / "by_hand"
    _fake_run(src, cfg.train.steps, ([1, 0, 1], [0, 0, 1]))
    d = cfg.to_dict()
    d["name"], d["runs_dir"] = "by_hand", "elsewhere"
    (src / "config.json").write_text(json.dumps(d))
    dst = TB.import_run(str(src), cells, "cpu", str(tmp_path / "runs"), "H100, session 6")
    assert os.path.basename(dst) == f"{TB.cell_config(cells[0], 'cpu').name}_seed1"
    prov = json.loads(open(os.path.join(dst, TB.PROVENANCE)).read())
    assert prov["imported"]["note"] == "H100, session 6" and prov["imported"]["name"] == "by_hand"
    res = TB.collect(cells[0], TB.cell_config(cells[0], "cpu", str(tmp_path / "runs")), [0, 1])
    assert [s for s, _, _ in res.done()] == [1] and res.summary("normal")["mean"] == pytest.approx(2 / 3)
    d["train"]["steps"] += 1  # another config: no cell has it
    (src / "config.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="none of the cells"):
        TB.import_run(str(src), cells, "cpu", str(tmp_path / "runs"), "")


@pytest.mark.slow
def test_table_job_end_to_end(tmp_path, capsys):
    """The whole job on a tiny synthetic dataset: two cells x two seeds trained (one program per
    cell) and evaluated batched, Table 4's shifted evaluation of the RGB-S seeds, the tables written;
    a second invocation trains nothing."""
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "train"))
    from rgbs_train_testutil import write_dataset

    ds = write_dataset(tmp_path / "demos.zarr")
    sets = [
        f"data.dataset={ds}",
        "data.image_size=48",
        "data.val_episodes=0",
        "data.num_demos=3",
        "train.steps=2",
        "train.batch_size=4",
        "train.save_every=2",
        "train.open_loop_every=0",
        "train.eval_every=0",
        "optim.warmup_steps=0",
        "policy.action_horizon=8",
        "policy.n_action_steps=4",
        "policy.head_config.down_dims=[32, 64, 128]",
        "eval.episodes=1",
        "eval.steps=4",
        "eval.videos=0",
        "eval.states=all",
    ]

    def job(tables, fusions, runs, *extra):
        a = [
            *tables,
            "--fusions",
            *fusions,
            "--seeds",
            "0",
            "1",
            "--preset",
            "cpu",
            "--runs-dir",
            str(tmp_path / runs),
            "--out",
            str(tmp_path / "results"),
            "--no-progress",
            *extra,
        ]
        return a + [x for s in sets for x in ("--set", s)]

    args = job(["table1", "table4"], ["vision", "rgbs"], "runs")
    assert TB.main(args) == 0
    out = capsys.readouterr().out
    assert out.count("training ") >= 2 and "random saliency shifts" in out
    md1 = (tmp_path / "results" / "cpu" / "table1.md").read_text()
    md4 = (tmp_path / "results" / "cpu" / "table4.md").read_text()
    import re

    assert re.search(r"\| DP \| Vision-Only \| \d+\.\d \(71\.9\) \|", md1)
    assert "not run" not in md1.split("## Intervals")[0] and "Concat" not in md1  # only the asked fusions
    assert "| DP | 0 px |" in md4 and "| DP | 100 px | not run" not in md4
    rec = json.loads(
        (tmp_path / "results" / "cpu" / "table4" / "pick_place_dp_rgbs_cpu_seed1_random_shift21px.json").read_text()
    )
    assert rec["results"]["random_shift"] == 21 and len(rec["results"]["episodes"]) == 2
    assert rec["provenance"]["train"]["command"].startswith("python -m rgbs_jax.tables table1 table4")
    assert rec["results"]["provenance"]["command"] == rec["provenance"]["train"]["command"]  # its evaluation
    assert rec["provenance"]["eval_random_shift21px"]["command"] == rec["provenance"]["train"]["command"]
    assert "trained by cpu: " in md4 and "`python -m rgbs_jax.tables table1 table4" in md4
    assert TB.main(args) == 0
    assert "training " not in capsys.readouterr().out
    # a third condition later: the trained seeds evaluated under it (one rollout per cell), no training
    after = args + ["--conditions", "normal", "occluded", "occluded_after_touch"]
    assert TB.main(after) == 0
    out = capsys.readouterr().out
    assert "training " not in out and out.count("under occluded_after_touch") == 5  # 2 cells + Table 4's 3 shifts
    md1 = (tmp_path / "results" / "cpu" / "table1.md").read_text()
    assert re.search(r"\| DP \| Vision-Only \| \d+\.\d \(71\.9\) \| \d+\.\d \(7\.4\) \| \d+\.\d \|", md1)
    res = json.loads(
        (
            tmp_path / "runs" / "pick_place_dp_vision_cpu_seed0" / "eval_occluded_after_touch" / "results.json"
        ).read_text()
    )
    assert [e["condition"] for e in res["episodes"]] == ["occluded_after_touch"]
    assert TB.main(after) == 0
    assert "under occluded_after_touch" not in capsys.readouterr().out
    # --seed-axis loop: the same cell trained seed by seed in another runs directory gives each
    # seed the run the vmapped program gave it (same losses), evaluated in one rollout
    assert TB.main(job(["table1"], ["vision"], "runs_loop", "--seed-axis", "loop")) == 0
    out = capsys.readouterr().out
    assert "training pick_place_dp_vision_cpu_seed0 (seed 0)" in out and "evaluating 2 seed(s) in one rollout" in out

    def losses(runs, seed):
        import csv

        with open(tmp_path / runs / f"pick_place_dp_vision_cpu_seed{seed}" / "metrics.csv") as f:
            return [float(r["train/loss"]) for r in csv.DictReader(f) if r.get("train/loss")]

    for seed in (0, 1):
        assert len(losses("runs_loop", seed)) >= 1
        np.testing.assert_allclose(losses("runs_loop", seed), losses("runs", seed), rtol=2e-4)
        res = json.loads(
            (tmp_path / "runs_loop" / f"pick_place_dp_vision_cpu_seed{seed}" / "eval" / "results.json").read_text()
        )
        assert res["step"] == 2 and len(res["episodes"]) == 2


def test_results_dir_keeps_presets_apart_without_nesting_twice():
    """The GPU protocol's tables go to --out itself, another preset's to <out>/<preset>/, and an
    --out that already names the preset's folder is used as it is (not results/cpu/cpu/)."""
    assert TB.results_dir("results", "gpu") == "results"
    assert TB.results_dir("results", "cpu") == os.path.join("results", "cpu")
    assert TB.results_dir("results/cpu", "cpu") == "results/cpu"
    assert TB.results_dir("results/cpu/", "cpu") == "results/cpu/"
    assert TB.results_dir("cpu_results", "cpu") == os.path.join("cpu_results", "cpu")
