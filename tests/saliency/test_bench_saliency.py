"""The saliency benchmark's entry point runs for a tiny configuration and writes its table."""

import dataclasses
import json

import pytest

from rgbs_jax.bench import saliency as bench


def test_main_writes_json_and_markdown(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = [
        "--quick",
        "--worlds",
        "1,2",
        "--contacts",
        "5",
        "--resolutions",
        "12",
        "--contacts-per-step",
        "1,4",
        "--repeats",
        "1",
    ]
    bench.main(args + ["--out", str(out)])
    printed = capsys.readouterr().out
    assert "| saliency_views | chunked cps=4 | 2 x 2 | 5 | 12^2 |" in printed
    data = json.loads(out.read_text())
    rows = [r for r in data["rows"] if r["bench"] == "saliency_views"]
    assert len(rows) == 2 * 4  # 2 batches x (dense + 2 chunk sizes + reduce)
    tactile = [r for r in data["rows"] if r["bench"] == "tactile_step"]
    assert [r["worlds"] for r in tactile] == [1, 2] and all(r["speedup"] > 0 for r in tactile)
    assert all(r["note"].startswith("max |jax - numpy|") for r in tactile)
    for r in rows:
        assert r["ms_per_call"] > 0 and r["maps_per_s"] > 0
        if r["impl"].startswith("dense"):
            assert r["note"] == ""
        else:  # each renderer's maps are compared with the baseline's
            assert r["speedup"] > 0 and r["speedup_note"] == ""
            assert r["note"].startswith("max diff vs dense ")
            assert float(r["note"].split()[-1]) < 1e-5
    md = tmp_path / "bench.md"
    bench.main(args + ["--only", "saliency_views", "--out", str(md)])
    assert md.read_text().startswith("Saliency benchmark on")


def test_dense_baseline_skipped_past_its_memory_budget():
    config = dataclasses.replace(
        bench.BenchConfig.quick(),
        worlds=(1, 4),
        contacts=(6,),
        resolutions=(10,),
        contacts_per_step=(2,),
        repeats=1,
        dense_max_bytes=4.0 * 2 * 6 * 10 * 10,
    )  # fits 1 world only
    rows = bench.bench_saliency_views(config)
    skipped = [r for r in rows if r.note.startswith("skipped")]
    assert [(r.impl, r.worlds) for r in skipped] == [("dense (baseline)", 4)]
    big = [r for r in rows if r.impl.startswith("chunked") and r.worlds == 4]
    assert big[0].speedup_note == "*" and big[0].speedup > 0


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="worlds"):
        bench.BenchConfig(worlds=(0,))
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--only", "nope"])
    with pytest.raises(ValueError, match="renderers"):
        bench.BenchConfig(renderers=("fold", "cuda"))
    with pytest.raises(SystemExit, match="renderers"):
        bench.main(["--quick", "--renderers", "cuda"])


def test_a_failing_pallas_kernel_is_a_row_not_a_crash(monkeypatch):
    """On a GPU the Pallas kernel compiles through Triton; if that fails the benchmark reports it in
    the row's note and goes on with the other renderers (here the failure is simulated on a CPU)."""
    views = bench.render_saliency_views

    def views_or_broken_pallas(*args, renderer=None, **kwargs):
        if renderer == "pallas":
            raise RuntimeError("triton: PTX compilation failed\nmore detail")
        return views(*args, renderer=renderer, **kwargs)

    monkeypatch.setattr(bench.jax, "default_backend", lambda: "gpu")  # keeps "pallas" in the run
    monkeypatch.setattr(bench, "render_saliency_views", views_or_broken_pallas)
    config = dataclasses.replace(
        bench.BenchConfig.quick(),
        worlds=(1,),
        contacts=(6,),
        resolutions=(10,),
        contacts_per_step=(2,),
        renderers=("fold", "pallas"),
        repeats=1,
    )
    rows = bench.bench_saliency_views(config)
    assert [r.impl for r in rows] == ["dense (baseline)", "chunked cps=2", "pallas"]
    assert rows[-1].ms_per_call is None
    assert rows[-1].note == "failed: RuntimeError: triton: PTX compilation failed"
    assert rows[1].ms_per_call > 0
