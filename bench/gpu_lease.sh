#!/usr/bin/env bash
# A GPU job longer than one device call (10 minutes each), on one held machine:
#
#   bash bench/gpu_lease.sh start CMD...   # CMD in its own process session (setsid): it outlives
#                                          # the call; its output goes to $LEASE_DIR/job.log
#   bash bench/gpu_lease.sh watch SECONDS  # follow it for SECONDS (or until it ends), then bring
#                                          # back under $OUT its log and the small files of its runs
#
# Call `watch` again right after each call returns (the machine goes back 30 s after a call)
# until it prints "job done". Every `watch` packs what exists so far, so a lease that ends early
# still brings back every finished run: $OUT/lease.tgz holds, for each run under
# $LEASE_DIR/runs, its config, metrics, provenance and evaluations (not checkpoints, not the
# dataset), and $LEASE_DIR/results (the tables). Here, after the lease:
#   mkdir -p /tmp/lease && tar -xzf lease.tgz -C /tmp/lease
#   python -m rgbs_jax.tables table1 --preset gpu --runs-dir results/runs --import /tmp/lease/runs/<run> ...
set -uo pipefail
OUT="${OUT:-bench_out}"
L="${LEASE_DIR:-/root/lease}"
mkdir -p "$OUT" "$L"

pack() {  # the small files of every run and the tables, in one file ($OUT holds at most 8)
  (cd "$L" && find runs results -maxdepth 4 \( -name config.json -o -name metrics.csv -o -name '*.png' \
      -o -name provenance.json -o -name 'results*.json' -o -name results.md -o -name '*.md' \
      -o -name 'table*.json' -o -name 'episodes*.json' \) -not -path 'runs/data/*' -print0 2>/dev/null \
    | tar -czf "$OUT/lease.tgz" --null -T - 2>&1 | tail -n 2)
  for f in job.log times.txt gpu.txt; do [ -f "$L/$f" ] && cp "$L/$f" "$OUT/"; done
  ls -la "$OUT" | tail -n +2
}

case "${1:-}" in
  start)
    shift
    [ $# -gt 0 ] || { echo "usage: gpu_lease.sh start CMD..."; exit 2; }
    [ -f "$L/pid" ] && kill -0 "$(cat "$L/pid")" 2>/dev/null && { echo "a job is running: pid $(cat "$L/pid")"; exit 1; }
    rm -f "$L/done"
    { nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
      python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } >"$L/gpu.txt" 2>&1
    echo "$(date +%T) start: $*" >>"$L/times.txt"
    export PYTHONUNBUFFERED=1 LEASE_DIR="$L"
    setsid nohup bash -c '"$@"; rc=$?; echo "$(date +%T) exit $rc" >>"$LEASE_DIR/times.txt"; echo $rc >"$LEASE_DIR/done"' \
      job "$@" >>"$L/job.log" 2>&1 </dev/null &
    echo $! >"$L/pid"
    echo "started pid $! ($(date +%T)); log $L/job.log" ;;
  watch)
    secs="${2:-540}"
    t0=$SECONDS
    while [ $((SECONDS - t0)) -lt "$secs" ] && [ ! -f "$L/done" ]; do sleep 5; done
    if [ -f "$L/done" ]; then echo "job done: exit $(cat "$L/done")"; else echo "job running ($(date +%T))"; fi
    tail -n 40 "$L/job.log" 2>/dev/null
    pack ;;
  *) echo "usage: gpu_lease.sh start CMD... | watch SECONDS"; exit 2 ;;
esac
