"""The ledger of experiments (`rgbs_jax.ledger`) on hand-made run directories and on results/."""

import csv
import hashlib
import json
import os

import pytest

from rgbs_jax import ledger

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _write(path, obj):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        if isinstance(obj, str):
            f.write(obj)
        else:
            json.dump(obj, f)


def _entry(cmd, time, **kw):
    return {"command": cmd, "commit": "0123456789abcdef0123", "device": "cpu: cpu x 1", "time": time, **kw}


def _results(rates, n, step):
    episodes = []
    for cond, k in rates.items():
        episodes += [{"condition": cond, "success": i < k} for i in range(n)]
    return {"success": {c: k / n for c, k in rates.items()}, "episodes": episodes, "step": step, "run": "a"}


@pytest.fixture
def records(tmp_path):
    """runs/a (trained twice, evaluated in two conditions), its table record, a standalone
    evaluation, an imported run and its unrecorded source, an unrecorded run and result."""
    runs, raw, out = tmp_path / "runs", tmp_path / "raw", tmp_path / "out"
    cfg = {"name": "a", "runs_dir": str(runs), "train": {"seed": 1, "steps": 20}}
    train = _entry(
        "python -m rgbs_jax.train --seeds 1 | tee log",
        "2026-12-18T10:00:00+0000",
        resumed_from=10,
        previous=_entry("python -m rgbs_jax.train --seeds 1", "2026-12-18T09:00:00+0000"),
    )
    ev = _entry("python -m rgbs_jax.evaluate --run runs/a", "2026-12-18T11:00:00+0000")
    ev2 = _entry("python -m rgbs_jax.evaluate --run runs/a --conditions occluded_no_touch", "2026-12-18T11:30:00+0000")
    prov = {"train": train, "eval": ev, "eval_no_touch": ev2}
    _write(str(runs / "a" / "provenance.json"), prov)
    _write(str(runs / "a" / "config.json"), cfg)
    _write(str(runs / "a" / "metrics.csv"), "step,train/loss,val/open_loop_mae_heldout\n10,0.5,\n20,0.01,0.05\n")
    res = _results({"normal": 1, "occluded": 0}, 2, 20)
    _write(str(runs / "a" / "eval" / "results.json"), res)
    _write(str(runs / "a" / "eval_no_touch" / "results.json"), _results({"occluded_no_touch": 2}, 2, 20))
    _write(
        str(out / "table1" / "a.json"),
        {"table": "table1", "run_dir": str(runs / "a"), "seed": 1, "provenance": prov, "config": cfg, "results": res},
    )
    _write(
        str(raw / "s1" / "eval_all" / "results.json"),
        {
            **_results({"normal": 3}, 4, 20),
            "provenance": _entry("python -m rgbs_jax.evaluate --states all", "2026-12-18T12:00:00+0000"),
        },
    )
    _write(str(raw / "old" / "proto" / "config.json"), {"name": "proto", "train": {"seed": 0}})
    _write(str(raw / "old" / "proto" / "eval" / "results.json"), _results({"normal": 2}, 2, 5))
    _write(
        str(runs / "b" / "provenance.json"),
        {
            "imported": {
                "from": "/elsewhere/raw/old/proto",
                "name": "proto",
                "time": "2026-12-17T08:00:00+0000",
                "note": "NVIDIA H100 80GB HBM3 (jax 0.11.2), session 6, code at commit b21be05, one run per seed",
            }
        },
    )
    _write(str(runs / "b" / "config.json"), {"name": "b", "runs_dir": "/other", "train": {"seed": 0}})
    _write(str(runs / "b" / "eval" / "results.json"), _results({"normal": 2}, 2, 5))
    _write(str(raw / "old" / "other" / "config.json"), {"name": "other"})
    _write(str(raw / "old" / "lone" / "results.json"), _results({"normal": 0}, 1, 5))
    return tmp_path


def test_rows_from_run_dirs_table_records_and_standalone_results(records):
    rows, unrecorded = ledger.collect([str(records / "runs"), str(records / "out"), str(records / "raw")])
    by_id = {r.id: r for r in rows}
    assert [r.id for r in rows] == [
        "20261217T0800-b-imported",
        "20261218T0900-a-train",
        "20261218T1000-a-train",
        "20261218T1100-a-eval",
        "20261218T1130-a-eval_no_touch",
        "20261218T1200-a-eval_all",
    ]
    a_train = by_id["20261218T1000-a-train"]
    assert a_train.headline == "step 20, loss 0.01, open-loop MAE (held-out) 0.05"
    assert a_train.commit == "0123456789abcdef0123" and a_train.device == "cpu: cpu x 1"
    # the run directory and the table's record hold the same jobs: one row each, both records listed
    assert a_train.records == [
        str(records / "runs" / "a" / "provenance.json"),
        str(records / "out" / "table1" / "a.json"),
    ]
    assert by_id["20261218T0900-a-train"].headline.startswith("an earlier job of this key")
    assert by_id["20261218T1100-a-eval"].headline == "normal 50.0 % (1 / 2), occluded 0.0 % (0 / 2); step 20"
    assert by_id["20261218T1130-a-eval_no_touch"].headline == "occluded_no_touch 100.0 % (2 / 2); step 20"
    assert by_id["20261218T1200-a-eval_all"].headline == "normal 75.0 % (3 / 4); step 20"
    imp = by_id["20261217T0800-b-imported"]
    assert (imp.commit, imp.device) == ("b21be05", "NVIDIA H100 80GB HBM3")
    assert imp.command == "imported from /elsewhere/raw/old/proto"
    # the import's source is accounted for; the other old run and the lone result are listed apart
    assert sorted(os.path.relpath(u.path, records) for u in unrecorded) == [
        os.path.join("raw", "old", "lone", "results.json"),
        os.path.join("raw", "old", "other"),
    ]


def test_config_hash_ignores_name_and_runs_dir_only():
    a = {"name": "a", "runs_dir": "/x", "train": {"seed": 1, "steps": 20}, "task": "pick_place"}
    want = hashlib.sha256(b'{"task":"pick_place","train":{"seed":1,"steps":20}}').hexdigest()[:12]
    assert ledger.config_hash(a) == want
    assert ledger.config_hash({**a, "name": "b", "runs_dir": "/y"}) == want
    assert ledger.config_hash({**a, "train": {"seed": 2, "steps": 20}}) != want
    assert ledger.config_hash(None) == "-"


def test_cli_writes_markdown_json_csv_and_checks(records, capsys):
    out = str(records / "ledger" / "ledger.md")
    dirs = [str(records / "runs"), str(records / "out"), str(records / "raw")]
    assert ledger.main([*dirs, "--out", out]) == 0
    md = open(out).read()
    assert "`python -m rgbs_jax.train --seeds 1 \\| tee log`" in md  # a pipe in a command does not split the cell
    assert "[../runs/a/provenance.json](../runs/a/provenance.json)" in md
    assert "## Without provenance" in md and "../raw/old/other" in md
    doc = json.load(open(out[:-3] + ".json"))
    with open(out[:-3] + ".csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["id"] for r in table] == [r["id"] for r in doc["rows"]] and len(table) == 6
    assert table[2]["records"] == "../runs/a/provenance.json ../out/table1/a.json"
    assert ledger.main([*dirs, "--out", out, "--check"]) == 0
    _write(str(records / "runs" / "a" / "eval" / "results.json"), _results({"normal": 2, "occluded": 0}, 2, 20))
    assert ledger.main([*dirs, "--out", out, "--check"]) == 1
    assert "out of date" in capsys.readouterr().err


def test_bad_records_are_named(tmp_path):
    _write(str(tmp_path / "r" / "provenance.json"), "{not json")
    with pytest.raises(ledger.LedgerError, match=r"r/provenance.json: not valid JSON"):
        ledger.collect([str(tmp_path)])
    _write(str(tmp_path / "r" / "provenance.json"), {"train": "yesterday"})
    with pytest.raises(ledger.LedgerError, match=r"entry 'train' is str"):
        ledger.collect([str(tmp_path)])
    with pytest.raises(ledger.LedgerError, match="nowhere: not a directory"):
        ledger.collect([str(tmp_path / "nowhere")])


def test_committed_results_give_the_gpu_imports():
    """results/ holds the six GPU runs of Table 1 imported from session 6 (H100, commit b21be05)."""
    rows, _ = ledger.collect([os.path.join(ROOT, "results")])
    gpu = [f"pick_place_dp_{f}_gpu_seed{s}" for f in ("rgbs", "vision") for s in range(3)]
    imported = [r for r in rows if r.job == "imported" and r.run in gpu]
    assert sorted(r.run for r in imported) == sorted(gpu)
    assert {(r.commit, r.device) for r in imported} == {("b21be05", "NVIDIA H100 80GB HBM3")}
    assert all(len(r.records) == 2 for r in imported)  # results/runs/<run>/ and results/table1/<run>.json
