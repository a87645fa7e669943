"""`python -m rgbs_jax.faults [--only collect,train,files,inputs,physics] [--quick] [--dir DIR]
[--out FILE] [--seed S]`: runs the fault suite on the CPU and prints its table (rgbs_jax.faults)."""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path

GROUPS = ("collect", "train", "files", "inputs", "physics")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.faults", description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default=",".join(GROUPS), help=f"comma-separated groups of {GROUPS}")
    p.add_argument("--quick", action="store_true", help="3 kill trials per group instead of 20, shorter runs")
    p.add_argument("--kills", type=int, default=None, help="kill trials per group (default 20, --quick 3)")
    p.add_argument(
        "--dir",
        default=None,
        help="scratch directory (default: a new temporary one); reused reference runs make a second run faster",
    )
    p.add_argument("--out", default=None, help="also write the table and every trial to this markdown file")
    p.add_argument("--json", default=None, help="also write every trial as JSON")
    p.add_argument("--seed", type=int, default=0, help="seed of the kill delays and damaged bytes")
    a = p.parse_args(argv)
    only = [g for g in a.only.split(",") if g]
    unknown = [g for g in only if g not in GROUPS]
    if unknown:
        p.error(f"--only names unknown groups {unknown}; known: {list(GROUPS)}")
    kills = a.kills if a.kills is not None else (3 if a.quick else 20)
    if kills < 1:
        p.error(f"--kills must be >= 1, got {kills}")
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    from rgbs_jax.faults import format_failures, format_table
    from rgbs_jax.faults.workspace import Workspace

    root = Path(a.dir) if a.dir else Path(tempfile.mkdtemp(prefix="rgbs_faults_"))
    ws = Workspace(root, episodes=20 if a.quick else 60, train_steps=120 if a.quick else 300)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(ws.root / "xla_cache")
    rng = random.Random(a.seed)
    results = []
    t0 = time.perf_counter()
    for g in only:
        print(f"== {g} ({time.strftime('%H:%M:%S')})", flush=True)
        if g == "collect":
            from rgbs_jax.faults.kills import collection_kills

            r = collection_kills(ws, kills, rng)
        elif g == "train":
            from rgbs_jax.faults.kills import training_kills

            r = training_kills(ws, kills, rng)
        elif g == "files":
            from rgbs_jax.faults.damage import damaged_files

            r = damaged_files(ws, rng)
        elif g == "inputs":
            from rgbs_jax.faults.inputs import bad_inputs

            r = bad_inputs(ws, rng)
        else:
            from rgbs_jax.faults.physics import physics_faults

            r = physics_faults(ws, rng)
        for o in r.outcomes:
            print(f"  {'ok  ' if o.ok else 'FAIL'} {o.case}: {o.detail}", flush=True)
        results.append(r)
    table = format_table(results)
    fails = format_failures(results)
    print(f"\nfault suite in {ws.root} ({time.perf_counter() - t0:.0f} s)\n\n{table}")
    if fails:
        print(f"\nfailures:\n{fails}")
    if a.out:
        lines = [table, ""]
        for r in results:
            lines += (
                [f"### {r.fault}", ""]
                + [f"- {'ok' if o.ok else 'FAIL'} {o.case}: {o.detail}" for o in r.outcomes]
                + [""]
            )
        Path(a.out).write_text("\n".join(lines))
    if a.json:
        Path(a.json).write_text(
            json.dumps(
                [
                    {
                        "group": r.name,
                        "fault": r.fault,
                        "lost": r.lost,
                        "checked": r.checked,
                        "seconds": r.seconds,
                        "trials": [vars(o) for o in r.outcomes],
                    }
                    for r in results
                ],
                indent=1,
            )
        )
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
