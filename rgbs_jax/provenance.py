"""Where a run's outputs come from: the command, commit, device and time of each job that wrote them.

Every run directory holds `provenance.json`, one entry per job that wrote into it, keyed by what
the job made: "train" (`python -m rgbs_jax.train`, `rgbs_jax.tables`, or any caller of
`train.train` / `train.train_seeds`), the name of each evaluation directory ("eval",
"eval_random_shift7px", ...: `evaluate.evaluate_runs`) and "imported" (`tables --import`). A job
that writes a key again (a resumed training, a repeated evaluation) keeps the earlier entry under
"previous", so a run's history is never overwritten. Each evaluation's results.json carries its
own entry as well ("provenance").

    entry = provenance.job_entry()   # {"command", "commit", "device", "time"}
    provenance.record([run_dir], "train", resumed_from=1000)
    provenance.read(run_dir)["train"]["command"]
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence

FILE = "provenance.json"


def git_commit() -> str:
    """HEAD of the checkout this package runs from, "+dirty" if tracked files differ from it,
    "unknown" outside a git checkout (an installed wheel)."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def device_name() -> str:
    """The default backend's first device and the device count, e.g. "gpu: NVIDIA H100 80GB HBM3 x 1"."""
    import jax

    d = jax.devices()[0]
    return f"{d.platform}: {getattr(d, 'device_kind', '?')} x {jax.device_count()}"


def invocation() -> str:
    """The command line of this process as a user would type it: `python -m <module> <args>` when
    it was started with -m (sys.argv[0] is then the module's file), else `python <script> <args>`."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and spec.name:
        name = spec.name[: -len(".__main__")] if spec.name.endswith(".__main__") else spec.name
        head = ["python", "-m", name]
    else:
        head = ["python", sys.argv[0] if sys.argv and sys.argv[0] else "-c"]
    return " ".join(shlex.quote(x) for x in head + sys.argv[1:])


_COMMAND: list[str] = []  # the command of the CLI running now (`cli_command`), innermost last


@contextlib.contextmanager
def cli_command(module: str, argv: Sequence[str] | None):
    """Context of a CLI's `main(argv)`: inside it, jobs record the command
    `python -m <module> <argv>` (default argv: sys.argv[1:]), also when `main` is called from
    Python (a test, `rgbs_jax.tables`) rather than from the shell. Yields that command."""
    args = list(sys.argv[1:] if argv is None else argv)
    _COMMAND.append(" ".join(shlex.quote(x) for x in ["python", "-m", module, *args]))
    try:
        yield _COMMAND[-1]
    finally:
        _COMMAND.pop()


def job_entry(command: str | None = None, **extra) -> dict:
    """This job's entry: command (default: the running CLI's (`cli_command`), else
    `invocation()`), commit, device, time, and `extra`."""
    if command is None:
        command = _COMMAND[-1] if _COMMAND else invocation()
    return {
        "command": command,
        "commit": git_commit(),
        "device": device_name(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **extra,
    }


def read(run_dir: str) -> dict:
    """The run's provenance ({} when it has none or the file is unreadable)."""
    try:
        with open(os.path.join(run_dir, FILE)) as f:
            out = json.load(f)
    except (FileNotFoundError, ValueError):
        return {}
    return out if isinstance(out, dict) else {}


def record(run_dirs: Sequence[str], what: str, entry: dict | None = None, **extra) -> dict:
    """Writes `entry` (default: `job_entry(**extra)`) as key `what` of each run's provenance.json
    (atomically); an entry already there is kept under the new one's "previous". Returns the entry."""
    from rgbs_jax import checkpoint as ckpt

    entry = dict(entry) if entry is not None else job_entry(**extra)
    for d in run_dirs:
        os.makedirs(d, exist_ok=True)
        prov = read(d)
        new = dict(entry)
        if what in prov:
            new["previous"] = prov[what]
        prov[what] = new
        ckpt.write_json_atomic(os.path.join(d, FILE), prov)
    return entry


def describe(entry: dict | None) -> str:
    """One line for a table: `<device>, commit <12 hex>: \\`<command>\\`` (and its "note"), the
    import note, or "not recorded"."""
    if not entry:
        return "not recorded"
    if "from" in entry:  # an "imported" entry (`tables --import`)
        return f"imported: {entry.get('note') or entry.get('from')}"
    out = f"{entry.get('device', '?')}, commit {str(entry.get('commit', '?'))[:12]}: `{entry.get('command', '')}`"
    return out + (f" ({entry['note']})" if entry.get("note") else "")
