#!/bin/bash
# post.sh NAME PIDFILE: after the training of /tmp/s23/encoder/runs/NAME ends, its closed loop on the
# 49 demo-range states (eval49.sh), then the open-loop diagnostics at step 2000, then (RGB-S) touch_pathway.
cd /work/wt/s23-encoder && . /work/venv/bin/activate && export PYTHONPATH=$PWD
NAME=$1; PIDF=$2; R=/tmp/s23/encoder/runs/$NAME; D=/tmp/s23/encoder
while kill -0 "$(cat "$PIDF")" 2>/dev/null; do sleep 20; done
bench/raw/2026-12-18-cpu-session23/s23-encoder/eval49.sh $R 2000 $D/eval/${NAME}_2000
nice -n 10 python -m rgbs_jax.diagnostics $R --step 2000 --json $D/diag_${NAME}_2000.json > $D/logs/diag_${NAME}_2000.log 2>&1
if [ "${NAME#rgbs}" != "$NAME" ]; then
  nice -n 10 python -m rgbs_jax.bench.touch_pathway $R --grad-keys 4 --scales 1 3 10 --json $D/pathway_${NAME}_2000.json \
    > $D/logs/pathway_${NAME}_2000.log 2>&1
fi
