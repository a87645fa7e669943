"""The ledger of experiments, written from what the runs recorded: `python -m rgbs_jax.ledger`.

One row per job that trained or evaluated a run (the entries of each run's `provenance.json`,
`rgbs_jax.provenance`): id, date, commit, machine, command, config hash and headline result,
with a link to the record it was read from. Three kinds of record are read under the given
directories (default `results` and `bench/raw`):

- a run directory (`provenance.json`, with `config.json`, `metrics.csv` and the evaluations'
  `results.json` beside it): one row per entry ("train", "eval", "eval_<...>", "imported") and
  per entry kept under "previous" (a resumed training, a repeated evaluation);
- a table's per-run record (`<out>/<table>/<run>.json`, `tables.write_table`: the run's
  provenance, config and results): its jobs, merged with the run directory's when both are read;
- an evaluation's `results.json` with its own "provenance" (`evaluate.evaluate_runs`) outside a
  run directory that records it.

The same job read from several records is one row (same run, job and start time), listing each
record. Runs and results that recorded no provenance (written before `rgbs_jax.provenance`
existed) are listed apart, unless an imported run names them as its source.

The config hash is the sha256 of the canonical JSON (sorted keys, no spaces) of the run's stored
config.json without `name` and `runs_dir`, the fields that do not change the experiment
(`tables._same_experiment`), first 12 hex digits: two rows with one hash ran the same config.

    python -m rgbs_jax.ledger results bench/raw --out results/ledger.md   # + ledger.json, ledger.csv
    rows, unrecorded = ledger.collect(["results"])
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import io
import json
import os
import re
import sys
from collections.abc import Iterator, Mapping, Sequence

from rgbs_jax import provenance

DEFAULT_DIRS = ("results", "bench/raw")
HASH_IGNORED = ("name", "runs_dir")  # fields that name a run but do not change the experiment
_TABLE_KEYS = {"table", "provenance", "results", "run_dir"}  # a table's per-run record
_SKIP_DIRS = {".git", "checkpoints", "__pycache__", "videos", "dataset", "datasets"}


class LedgerError(ValueError):
    """A record the ledger cannot read: names the file and the field."""


@dataclasses.dataclass
class Row:
    """One job: what ran (command, commit, machine), when, on which config, with what result."""

    id: str
    date: str
    time: str
    run: str
    job: str
    commit: str
    device: str
    command: str
    config_hash: str
    headline: str
    records: list[str]
    note: str = ""


@dataclasses.dataclass
class Unrecorded:
    """A run or an evaluation that recorded no provenance: where it is and what it measured."""

    path: str
    run: str
    config_hash: str
    headline: str


# ----------------------------------------------------------------------------- reading


def config_hash(config: Mapping | None) -> str:
    """First 12 hex digits of the sha256 of `config`'s canonical JSON without name and runs_dir;
    "-" for no config."""
    if not isinstance(config, Mapping):
        return "-"
    kept = {k: v for k, v in config.items() if k not in HASH_IGNORED}
    return hashlib.sha256(json.dumps(kept, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]


def _load_json(path: str) -> object:
    try:
        with open(path) as f:
            return json.load(f)
    except ValueError as e:
        raise LedgerError(f"{path}: not valid JSON ({e})") from e


def _load_dict(path: str) -> dict | None:
    """A JSON object, None when the file is missing; LedgerError for broken JSON or another type."""
    if not os.path.exists(path):
        return None
    out = _load_json(path)
    if not isinstance(out, dict):
        raise LedgerError(f"{path}: expected a JSON object, got {type(out).__name__}")
    return out


def eval_headline(results: Mapping | None) -> str:
    """Success per condition, `normal 87.6 % (106 / 121), occluded 7.4 % (9 / 121); step 5000`."""
    if not isinstance(results, Mapping) or not isinstance(results.get("success"), Mapping):
        return "no results recorded"
    counts: dict[str, list[int]] = {}
    for e in results.get("episodes") or []:
        if isinstance(e, Mapping) and "condition" in e:
            c = counts.setdefault(e["condition"], [0, 0])
            c[0] += bool(e.get("success"))
            c[1] += 1
    parts = []
    for cond, rate in results["success"].items():
        text = f"{cond} {100 * float(rate):.1f} %"
        if cond in counts:
            text += f" ({counts[cond][0]} / {counts[cond][1]})"
        parts.append(text)
    out = ", ".join(parts)
    return out + (f"; step {results['step']}" if "step" in results else "")


def train_headline(metrics_csv: str | None, results: Mapping | None = None) -> str:
    """The last logged training loss and held-out open-loop MAE of `metrics.csv`
    (`step 2000, loss 0.0123, open-loop MAE 0.045`), else the evaluated step of `results`."""
    last: dict[str, tuple[int, str]] = {}
    if metrics_csv and os.path.exists(metrics_csv):
        with open(metrics_csv, newline="") as f:
            for row in csv.DictReader(f):
                for k, v in row.items():
                    if k and v not in (None, "") and k != "step":
                        last[k] = (int(float(row["step"])), v)
    parts = []
    if "train/loss" in last:
        step, loss = last["train/loss"]
        parts.append(f"step {step}, loss {float(loss):.4g}")
    for key, label in (
        ("val/open_loop_mae_heldout", "open-loop MAE (held-out)"),
        ("val/touch_effect_heldout", "touch effect (held-out)"),
    ):
        if key in last:
            parts.append(f"{label} {float(last[key][1]):.3g}")
    if parts:
        return ", ".join(parts)
    if isinstance(results, Mapping) and "step" in results:
        return f"trained to step {results['step']} (no metrics in this record)"
    return "no metrics recorded"


def _imported_fields(entry: Mapping) -> tuple[str, str]:
    """(commit, device) of an "imported" entry, which records them only in its free-text note."""
    note = str(entry.get("note") or "")
    commit = re.search(r"\bcommit ([0-9a-f]{7,40})\b", note)
    device = re.search(r"\b(NVIDIA [A-Za-z0-9 ]+?)(?= \(|,|$)", note)
    return (commit.group(1) if commit else "not recorded"), (device.group(1) if device else "not recorded")


def _entries(prov: Mapping, path: str) -> Iterator[tuple[str, dict, bool]]:
    """(job, entry, superseded) for each entry of a provenance dict and of its "previous" chain."""
    for job, entry in prov.items():
        depth = 0
        while entry is not None:
            if not isinstance(entry, Mapping):
                raise LedgerError(f"{path}: entry {job!r} is {type(entry).__name__}, not an object")
            yield job, dict(entry), depth > 0
            entry = entry.get("previous")
            depth += 1


def _results_files(run_dir: str) -> dict[str, dict]:
    """Evaluation results in a run directory by the job key they belong to: `<key>/results.json`,
    and the flat `results.json` ("eval") / `results_<x>.json` ("eval_<x>") of a copied run."""
    out = {}
    for name in sorted(os.listdir(run_dir)):
        path = os.path.join(run_dir, name)
        if name.startswith("eval") and os.path.isfile(os.path.join(path, "results.json")):
            out[name] = os.path.join(path, "results.json")
        elif name == "results.json":
            out.setdefault("eval", path)
        elif name.startswith("results_") and name.endswith(".json"):
            out.setdefault("eval_" + name[len("results_") : -len(".json")], path)
    return out


@dataclasses.dataclass
class _Job:
    run: str
    job: str
    entry: dict
    superseded: bool
    config: dict | None
    results: dict | None
    metrics: str | None
    record: str


def _run_dir_jobs(run_dir: str) -> tuple[list[_Job], set[str]]:
    """The jobs of a run directory and the result files they account for."""
    prov_path = os.path.join(run_dir, provenance.FILE)
    prov = _load_dict(prov_path) or {}
    config = _load_dict(os.path.join(run_dir, "config.json"))
    run = str((config or {}).get("name") or os.path.basename(os.path.normpath(run_dir)))
    files = _results_files(run_dir)
    metrics = os.path.join(run_dir, "metrics.csv")
    jobs, used = [], set()
    for job, entry, superseded in _entries(prov, prov_path):
        results = None
        if job == "imported" and "eval" in files:
            results = _load_dict(files["eval"])
        elif job in files and not superseded:
            results = _load_dict(files[job])
            used.add(files[job])
        jobs.append(
            _Job(run, job, entry, superseded, config, results, metrics if os.path.exists(metrics) else None, prov_path)
        )
    used.update(files.values())
    return jobs, used


def _table_record_jobs(path: str, record: dict) -> list[_Job]:
    prov = record.get("provenance") or {}
    if not isinstance(prov, Mapping):
        raise LedgerError(f"{path}: 'provenance' is {type(prov).__name__}, not an object")
    config = record.get("config") if isinstance(record.get("config"), dict) else None
    run = str((config or {}).get("name") or os.path.basename(os.path.normpath(str(record.get("run_dir")))))
    results = record.get("results") if isinstance(record.get("results"), dict) else None
    out = []
    for job, entry, superseded in _entries(prov, path):
        res = results if (job == "imported" or (job.startswith("eval") and not superseded)) else None
        if job == "train":
            res = results  # its evaluated step stands in for the metrics a table record lacks
        out.append(_Job(run, job, entry, superseded, config, res, None, path))
    return out


def _walk(root: str) -> Iterator[tuple[str, list[str], list[str]]]:
    for d, subdirs, files in os.walk(root):
        subdirs[:] = sorted(s for s in subdirs if s not in _SKIP_DIRS)
        yield d, subdirs, sorted(files)


def collect(dirs: Sequence[str]) -> tuple[list[Row], list[Unrecorded]]:
    """The ledger's rows (sorted by start time) and the unrecorded runs / results under `dirs`."""
    jobs: list[_Job] = []
    used: set[str] = set()
    candidates: list[str] = []  # results.json / run directories without provenance
    for root in dirs:
        if not os.path.isdir(root):
            raise LedgerError(f"{root}: not a directory")
        for d, _, files in _walk(root):
            if provenance.FILE in files:
                js, u = _run_dir_jobs(d)
                jobs += js
                used |= u
                continue
            if "config.json" in files:
                candidates.append(d)
            for name in files:
                path = os.path.join(d, name)
                if not name.endswith(".json") or name == "config.json":
                    continue
                if name == "results.json" or os.path.basename(d).startswith("table"):
                    candidates.append(path)
    unrecorded_dirs = []
    for path in candidates:
        if os.path.isdir(path):
            unrecorded_dirs.append(path)
            continue
        if path in used:
            continue
        data = _load_json(path)
        if not isinstance(data, dict):
            continue
        if _TABLE_KEYS <= data.keys():
            jobs += _table_record_jobs(path, data)
        elif isinstance(data.get("provenance"), Mapping) and "success" in data:
            run_dir = os.path.dirname(path)
            key = os.path.basename(run_dir) if os.path.basename(run_dir).startswith("eval") else "eval"
            jobs.append(_Job(str(data.get("run") or "?"), key, dict(data["provenance"]), False, None, data, None, path))
            used.add(path)
    rows = _rows(jobs)
    imported_from = {_tail(j.entry.get("from", "")) for j in jobs if j.job == "imported"}
    unrecorded = []
    for d in sorted(set(unrecorded_dirs)):
        files = _results_files(d)
        used.update(files.values())
        if _tail(d) in imported_from:
            continue
        config = _load_dict(os.path.join(d, "config.json"))
        res = _load_dict(files["eval"]) if "eval" in files else None
        unrecorded.append(
            Unrecorded(
                d, str((config or {}).get("name") or os.path.basename(d)), config_hash(config), eval_headline(res)
            )
        )
    for path in sorted(set(candidates) - used - set(unrecorded_dirs)):
        data = _load_json(path)
        if isinstance(data, dict) and "success" in data and not isinstance(data.get("provenance"), Mapping):
            unrecorded.append(Unrecorded(path, str(data.get("run") or "?"), "-", eval_headline(data)))
    return rows, unrecorded


def _tail(path: str, n: int = 2) -> str:
    """The last `n` components of a path: a run's identity across checkouts (/work/main/bench/raw/...)."""
    parts = [p for p in os.path.normpath(str(path)).split(os.sep) if p]
    return "/".join(parts[-n:])


def _rows(jobs: list[_Job]) -> list[Row]:
    merged: dict[tuple, Row] = {}
    for j in jobs:
        key = (j.run, j.job, str(j.entry.get("time") or ""))
        if key in merged:
            if j.record not in merged[key].records:
                merged[key].records.append(j.record)
            continue
        e = j.entry
        if j.job == "imported":
            commit, device = _imported_fields(e)
            command = f"imported from {e.get('from', '?')}"
            headline = eval_headline(j.results)
        else:
            commit, device, command = (
                str(e.get("commit", "not recorded")),
                str(e.get("device", "?")),
                str(e.get("command", "")),
            )
            if j.superseded:
                headline = "an earlier job of this key (resumed or repeated: the later row holds the outputs)"
            elif j.job == "train":
                headline = train_headline(j.metrics, j.results)
            else:
                headline = eval_headline(j.results)
        when = str(e.get("time") or "")  # an entry recorded afterwards may lack it
        merged[key] = Row(
            id="",
            date=when[:10] or "not recorded",
            time=when,
            run=j.run,
            job=j.job,
            commit=commit,
            device=device,
            command=command,
            config_hash=config_hash(j.config),
            headline=headline,
            records=[j.record],
            note=str(e.get("note") or ""),
        )
    rows = sorted(merged.values(), key=lambda r: (r.time, r.run, r.job))
    seen: dict[str, int] = {}
    for r in rows:
        base = f"{r.time[:16].replace('-', '').replace(':', '') or 'undated'}-{r.run}-{r.job}"
        seen[base] = seen.get(base, 0) + 1
        r.id = base if seen[base] == 1 else f"{base}-{seen[base]}"
    return rows


# ----------------------------------------------------------------------------- writing

FIELDS = (
    "id",
    "date",
    "commit",
    "device",
    "command",
    "config_hash",
    "headline",
    "run",
    "job",
    "time",
    "records",
    "note",
)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _link(path: str, base: str) -> str:
    rel = os.path.relpath(path, base).replace(os.sep, "/")
    return f"[{_cell(rel)}]({rel.replace(' ', '%20')})"


def ledger_markdown(rows: Sequence[Row], unrecorded: Sequence[Unrecorded], dirs: Sequence[str], base: str) -> str:
    """The ledger as Markdown; record links relative to `base` (the output file's directory)."""
    lines = [
        "# Ledger of experiments",
        "",
        f"Written by `python -m rgbs_jax.ledger {' '.join(dirs)}` from the runs' `provenance.json` "
        "(`rgbs_jax/ledger.py` says what is read); do not edit by hand. One row per job; the config "
        "hash is the stored config.json's without name and runs_dir (equal hashes: the same config).",
        "",
        "| id | date | commit | machine | command | config | headline result | record |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cmd = (f"`{_cell(r.command)}`" if r.command else "") + (f" ({_cell(r.note)})" if r.note else "")
        recs = "; ".join(_link(p, base) for p in r.records)
        commit = r.commit[:12] + ("+dirty" if r.commit.endswith("+dirty") else "")
        lines.append(
            f"| {_cell(r.id)} | {r.date} | {_cell(commit)} | {_cell(r.device)} | {cmd} | {r.config_hash} "
            f"| {_cell(r.headline)} | {recs} |"
        )
    if unrecorded:
        lines += [
            "",
            "## Without provenance",
            "",
            "Runs and evaluations written before runs recorded their provenance: no commit, machine or "
            "command on record (`bench/RESULTS.md` has them by session).",
            "",
            "| record | run | config | headline result |",
            "|---|---|---|---|",
        ]
        for u in unrecorded:
            lines.append(f"| {_link(u.path, base)} | {_cell(u.run)} | {u.config_hash} | {_cell(u.headline)} |")
    return "\n".join(lines) + "\n"


def _row_dict(r: Row, base: str) -> dict:
    d = dataclasses.asdict(r)
    d["records"] = [os.path.relpath(p, base).replace(os.sep, "/") for p in r.records]
    return {k: d[k] for k in FIELDS}


def write_ledger(out_md: str, dirs: Sequence[str] = DEFAULT_DIRS) -> tuple[str, str, str]:
    """Writes `out_md` and, beside it, the same rows as `.json` (with the unrecorded runs) and
    `.csv`. Returns the three paths."""
    rows, unrecorded = collect(dirs)
    base = os.path.dirname(os.path.abspath(out_md))
    stem = os.path.splitext(out_md)[0]
    row_dicts = [_row_dict(r, base) for r in rows]
    outputs = {
        out_md: ledger_markdown(rows, unrecorded, dirs, base),
        stem + ".json": json.dumps(
            {
                "format": "rgbs_jax.ledger",
                "dirs": list(dirs),
                "rows": row_dicts,
                "unrecorded": [
                    {**dataclasses.asdict(u), "path": os.path.relpath(u.path, base).replace(os.sep, "/")}
                    for u in unrecorded
                ],
            },
            indent=1,
        )
        + "\n",
    }
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS, lineterminator="\n")
    w.writeheader()
    for d in row_dicts:
        w.writerow({**d, "records": " ".join(d["records"])})
    outputs[stem + ".csv"] = buf.getvalue()
    os.makedirs(base, exist_ok=True)
    for path, text in outputs.items():
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return out_md, stem + ".json", stem + ".csv"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.ledger", description=__doc__.split("\n")[0])
    p.add_argument(
        "dirs", nargs="*", default=list(DEFAULT_DIRS), help=f"directories to read (default: {' '.join(DEFAULT_DIRS)})"
    )
    p.add_argument("--out", default="results/ledger.md", help="the Markdown ledger; .json and .csv go beside it")
    p.add_argument(
        "--check", action="store_true", help="write nothing; exit 1 if --out differs from what the records give"
    )
    args = p.parse_args(argv)
    if args.check:
        rows, unrecorded = collect(args.dirs)
        want = ledger_markdown(rows, unrecorded, args.dirs, os.path.dirname(os.path.abspath(args.out)))
        have = open(args.out).read() if os.path.exists(args.out) else ""
        if have != want:
            print(
                f"{args.out} is out of date: run python -m rgbs_jax.ledger {' '.join(args.dirs)} --out {args.out}",
                file=sys.stderr,
            )
            return 1
        print(f"{args.out}: up to date ({len(rows)} jobs)")
        return 0
    paths = write_ledger(args.out, args.dirs)
    rows, unrecorded = collect(args.dirs)
    print(f"{len(rows)} jobs, {len(unrecorded)} without provenance -> {', '.join(paths)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
