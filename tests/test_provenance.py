"""`rgbs_jax.provenance`: the command, commit and device of each job, kept per run directory."""

import json

import pytest

from rgbs_jax import provenance
from rgbs_jax.tables import run_origin


def test_cli_command_is_recorded_as_typed_and_scoped():
    with provenance.cli_command("rgbs_jax.train", ["--preset", "cpu", "--set", "name=a b"]) as cmd:
        assert cmd == "python -m rgbs_jax.train --preset cpu --set 'name=a b'"
        assert provenance.job_entry()["command"] == cmd
        with provenance.cli_command("rgbs_jax.evaluate", ["--run", "r"]):
            assert provenance.job_entry()["command"] == "python -m rgbs_jax.evaluate --run r"
        assert provenance.job_entry()["command"] == cmd
    with pytest.raises(RuntimeError):
        with provenance.cli_command("rgbs_jax.tables", ["table1"]):
            raise RuntimeError("a crash inside the job")
    # outside any CLI: this process's own command line (pytest's here), never a stale CLI's
    assert "rgbs_jax.tables" not in provenance.job_entry()["command"]
    e = provenance.job_entry("x", seeds=[1])
    assert e["command"] == "x" and e["seeds"] == [1] and e["device"].startswith("cpu: ")
    assert set(e) == {"command", "commit", "device", "time", "seeds"}


def test_record_keeps_the_earlier_entry(tmp_path):
    run = str(tmp_path / "run")
    first = provenance.record([run], "train", {"command": "first", "commit": "a"})
    provenance.record([run], "train", {"command": "resumed", "commit": "b"})
    provenance.record([run], "eval", {"command": "ev", "commit": "b"})
    prov = json.loads((tmp_path / "run" / provenance.FILE).read_text())
    assert prov["train"]["command"] == "resumed" and prov["train"]["previous"] == first
    assert prov["eval"] == {"command": "ev", "commit": "b"} and provenance.read(run) == prov
    (tmp_path / "run" / provenance.FILE).write_text("{not json")
    assert provenance.read(run) == {}  # unreadable: nothing recorded (the table says so)
    assert provenance.read(str(tmp_path / "missing")) == {}


def test_run_origin_names_training_and_a_different_evaluation(tmp_path):
    run = str(tmp_path / "run")
    assert run_origin(run, None) == "trained by not recorded"
    train = {"command": "python -m rgbs_jax.train --seeds 1 2", "commit": "0123456789abcdef", "device": "cpu: cpu x 1"}
    provenance.record([run], "train", train)
    assert (
        run_origin(run, {"provenance": train})
        == "trained by cpu: cpu x 1, commit 0123456789ab: `python -m rgbs_jax.train --seeds 1 2`"
    )
    ev = dict(train, command="python -m rgbs_jax.evaluate --run r --random-shift 7")
    provenance.record([run], "eval_random_shift7px", ev)
    got = run_origin(run, {}, "eval_random_shift7px")  # an older results.json: the run's entry of that directory
    assert got.endswith(
        "; evaluated (eval_random_shift7px) by cpu: cpu x 1, commit 0123456789ab: "
        "`python -m rgbs_jax.evaluate --run r --random-shift 7`"
    )
    provenance.record([run], "imported", {"from": "/elsewhere/run", "note": "H100, session 6"})
    assert run_origin(run, {"provenance": train}).startswith(
        "trained by imported: H100, session 6; evaluated (eval) by"
    )
    noted = provenance.describe(dict(train, note="recorded afterwards"))
    assert noted.endswith("(recorded afterwards)")
