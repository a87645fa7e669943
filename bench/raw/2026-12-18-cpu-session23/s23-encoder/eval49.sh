#!/bin/bash
# eval49.sh RUN_DIR STEP OUT: the closed-loop evaluation of one checkpoint on the 49 demo-range states,
# normal / occluded / occluded_no_touch, 300 steps, no videos (MuJoCo C, the CPU default), niced.
cd /work/wt/s23-encoder && . /work/venv/bin/activate && export PYTHONPATH=$PWD
RUN=$1; STEP=$2; OUT=$3
mkdir -p "$OUT"
/usr/bin/time -v nice -n 10 python -m rgbs_jax.evaluate --run "$RUN" --checkpoint "$STEP" --states demo_range \
  --episodes 49 --steps 300 --conditions normal occluded occluded_no_touch --videos 0 --out "$OUT" \
  > "$OUT.log" 2>&1
