"""The fault suite itself: `python -m rgbs_jax.faults --quick` (slow), and its table."""

import json
import subprocess
import sys

import pytest

from rgbs_jax.faults import GroupResult, Outcome, format_failures, format_table

# MuJoCo Warp pools the contact buffer of all worlds: one world over its share can change the
# contacts of the others (bench/RESULTS.md, issue 16's note). The suite reports it; this is the one
# trial expected to fail until the env attributes overflow per world.
KNOWN_FAILURES = {"contact buffer 4 per world, world 0 swinging"}


def test_table_counts_trials_and_failures():
    g = GroupResult(
        "x", "a fault", [Outcome("a", True), Outcome("b", False, "why")], lost="0", checked="c", seconds=1.2
    )
    table = format_table([g])
    assert "| a fault | 2 | 1 | 0 | c | 1 s |" in table
    assert format_failures([g]) == "- x: b: why"


def test_bad_arguments_are_refused():
    p = subprocess.run(
        [sys.executable, "-m", "rgbs_jax.faults", "--only", "collect,nope"], capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 2 and "unknown groups ['nope']" in p.stderr


@pytest.mark.slow
def test_quick_fault_suite(tmp_path):
    out = tmp_path / "faults.json"
    p = subprocess.run(
        [sys.executable, "-m", "rgbs_jax.faults", "--quick", "--dir", str(tmp_path / "ws"), "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=5400,
    )
    groups = json.loads(out.read_text())
    assert [g["group"] for g in groups] == ["collect", "train", "files", "inputs", "physics"], p.stdout[-3000:]
    failed = {t["case"] for g in groups for t in g["trials"] if not t["ok"]}
    assert failed <= KNOWN_FAILURES, (failed, p.stdout[-5000:])
    trials = {g["group"]: len(g["trials"]) for g in groups}
    assert trials["collect"] >= 3 and trials["train"] >= 3 and trials["files"] >= 30 and trials["inputs"] >= 20
