"""`python -m rgbs_jax.train` with no preset on a CPU picks the CPU preset and runs its first steps
(on a tiny synthetic dataset instead of collecting), writing the run directory layout."""

import json
import os

from rgbs_train_testutil import write_dataset

from rgbs_jax import train as T


def test_default_command_cpu_preset_first_steps(tmp_path, capsys):
    ds = write_dataset(tmp_path / "demos.zarr", image_size=64, episodes=2, length=12)
    argv = [
        "--runs-dir",
        str(tmp_path / "runs"),
        "--set",
        f"data.dataset={ds}",
        "--steps",
        "2",
        "--set",
        "train.save_every=1",
        "--set",
        "train.log_every=1",
        "--no-eval",
        "--no-export",
        "--no-progress",
    ]
    rc = T.main(argv)
    assert rc == 0
    out = capsys.readouterr().out
    assert "CPU preset" in out
    run = tmp_path / "runs" / "pick_place_dp_rgbs_cpu"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["preset"] == "cpu" and cfg["policy"]["head"] == "dp" and cfg["policy"]["fusion"] == "rgbs"
    assert cfg["data"]["image_size"] == 64 and cfg["train"]["batch_size"] == 16
    assert sorted(os.listdir(run / "checkpoints")) == ["1", "2"]
    assert (run / "normalizer.json").is_file() and (run / "metrics.csv").read_text().count("\n") == 3
    assert any(f.startswith("events.out.tfevents") for f in os.listdir(run / "tb"))
    # the run records the command that made it (rgbs_jax.provenance), as typed in a shell
    prov = json.loads((run / "provenance.json").read_text())
    assert prov["train"]["command"] == "python -m rgbs_jax.train " + " ".join(argv)
    assert prov["train"]["resumed_from"] is None and prov["train"]["device"].startswith("cpu")


def test_cli_refuses_bad_value(capsys):
    assert T.main(["--set", "train.steps=-3", "--print-config"]) == 2
    assert "train.steps=-3" in capsys.readouterr().err


def test_print_config(capsys):
    assert T.main(["--preset", "paper", "--set", "policy.head=act", "--print-config"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["optim"]["optimizer"] == "adamw" and d["policy"]["action_horizon"] == 16
