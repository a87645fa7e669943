#!/usr/bin/env bash
# Table 1 in our simulator: every fusion x seeds 0 1 2 with the GPU protocol, evaluated normal and
# occluded, written to results/table1.md (+ .png, per-run JSON) by `python -m rgbs_jax.tables`.
# Arguments go to it, e.g.:
#   train/table1.sh                                   # DP x pick_place (the paper's headline rows)
#   train/table1.sh --tasks all --heads all           # the whole table (54 cells x 3 seeds)
#   train/table1.sh --report-only                     # rewrite the table from the runs on disk
# The ablations: python -m rgbs_jax.tables table3 table4 table5
set -euo pipefail
cd "$(dirname "$0")/.."
exec python -m rgbs_jax.tables table1 "$@"
