#!/bin/bash
# pipeline.sh NAME [STEP]: after run NAME's training (its timed.sh pid) or, with STEP, as soon as
# checkpoint STEP is written (copied aside: keep=2 deletes it later): the closed-loop trace on the
# 49 demo-range states (normal, 400 steps) and its summaries. Everything under /tmp/s23/cpu.
cd /work/wt/s23-cpu; . /work/venv/bin/activate; export PYTHONPATH=$PWD
N=$1; S=$2; R=/tmp/s23/cpu/runs/$N; L=/tmp/s23/cpu/logs; B=bench/raw/2026-12-18-cpu-session22/s22-cpu; M=bench/raw/2026-12-18-cpu-session23/s23-cpu
STEPS=${STEPS:-400}
if [ -n "$S" ]; then
  D=$R/checkpoints/$S
  while [ ! -f $D/commit_success.txt ]; do sleep 15; done; sleep 5
  mkdir -p /tmp/s23/cpu/ck; cp -r $D /tmp/s23/cpu/ck/${N}_$S; R=/tmp/s23/cpu/ck/${N}_$S; T=${N}_$S
else
  while kill -0 $(cat $L/${PIDLOG:-$N}.log.pid) 2>/dev/null; do sleep 20; done; T=${N}_final
fi
O=/tmp/s23/cpu/trace_${T}_${STEPS}.npz
/tmp/s23/cpu/timed.sh $L/trace_$T.log python $B/trace.py $R 49 $STEPS $O normal
( cd $M; python $PWD/../../../../$B/summ.py $O; python $PWD/../../../../$B/analyze.py $O | tail -2;
  python reach_follow.py $O; python success_by_aim.py $O ) > /tmp/s23/cpu/trace_${T}_${STEPS}.txt 2>&1
