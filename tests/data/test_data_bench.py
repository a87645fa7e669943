"""The data benchmark entry point runs and prints its ratios (tiny sizes)."""

from rgbs_jax.bench import data as bench


def test_bench_runs(capsys):
    bench.main(
        [
            "--frames",
            "120",
            "--image",
            "8",
            "--contacts",
            "4",
            "--batch",
            "4",
            "--repeats",
            "2",
            "--write-episodes",
            "1",
        ]
    )
    out = capsys.readouterr().out
    assert "speed-up x" in out and "overhead x" in out and "total device memory" in out
