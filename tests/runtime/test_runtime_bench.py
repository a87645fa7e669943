"""Smoke test of the latency benchmark (slow: exports and compiles twice)."""

import pytest


@pytest.mark.slow
def test_bench_runs_and_reports_ratios():
    from rgbs_jax.bench.runtime import run

    r = run("tiny", steps=2, iters=1, native=(160, 120))
    assert r["baseline_ms"] > 0 and r["exported_ms"] > 0 and r["act_ms"] > 0
    assert r["exported_over_baseline"] == pytest.approx(r["exported_ms"] / r["baseline_ms"])
