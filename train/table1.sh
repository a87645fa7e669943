#!/usr/bin/env bash
# Reproduces the simulation rows of the paper's Table 1: 3 tasks x 3 heads x 6 fusions at Table 6
# hyperparameters, then collects every run's eval/results.md into runs/table1.md.
# Extra arguments go to every run (e.g. --preset cpu for a smoke pass).
set -euo pipefail
cd "$(dirname "$0")/.."
for task in pick_place cube_push rotate_cross; do
  for head in bc_mlp act dp; do
    for fusion in vision concat film clip cross_attn rgbs; do
      python -m rgbs_jax.train --config "train/${task}_${head}.toml" \
        --set "policy.fusion=${fusion}" --name "${task}_${head}_${fusion}" "$@"
    done
  done
done
{ for f in runs/*/eval/results.md; do tail -n 1 "$f" | sed "s|^|$(basename "$(dirname "$(dirname "$f")")") |"; done; } > runs/table1.md
echo "wrote runs/table1.md"
