#!/bin/bash
# Tiny evaluation and export through the CLIs of the tree in $1, outputs under $2 (a fresh
# directory): the before/after parity check of the evaluate/export settings refactor.
# Usage: parity.sh TREE OUT   (then compare.py OUT_BEFORE OUT_AFTER)
set -euo pipefail
TREE=$1; OUT=$2
mkdir -p "$OUT"
cd "$TREE"
export PYTHONPATH=$TREE:$TREE/tests/train
python - "$OUT" <<'PY'
import sys
from rgbs_train_testutil import make_checkpoint, tiny_cfg, write_dataset
out = sys.argv[1]
ds = str(write_dataset(f"{out}/demos.zarr"))
for s in (0, 1):
    make_checkpoint(tiny_cfg(out, ds, f"train.seed={s}", "eval.sampler=ddim", "eval.num_inference_steps=2",
                             name=f"p_seed{s}"), ds, seed=s)
PY
R0=$OUT/p_seed0; R1=$OUT/p_seed1
python -m rgbs_jax.evaluate --run $R0 $R1 --episodes 2 --steps 6 --videos 1 --seed 3 --random-shift 2 \
    --conditions normal occluded occluded_no_touch --worlds 4
python -m rgbs_jax.evaluate --run $R0 --episodes 1 --steps 4 --videos 0 --int8-weights --sampler ddpm \
    --inference-steps 3 --states demo_range
python -m rgbs_jax.export --checkpoint $R0 --out $OUT/plain.rgbs --platforms cpu
python -m rgbs_jax.export --checkpoint $R0 --out $OUT/fast.rgbs --platforms cpu --dtype bfloat16 --int8-weights \
    --conv1d patches --hoist-conditioning --steps 2
