#!/bin/bash
# After T1's training: closed-loop traces (49 demo-range states, 400 steps: success at 300 and 400),
# then the preset's own evaluation. Everything under /tmp/s22/cpu.
cd /work/wt/s22-cpu; . /work/venv/bin/activate; export PYTHONPATH=$PWD
R=/tmp/s22/cpu/runs/T1_d47; L=/tmp/s22/cpu/logs
while kill -0 $(cat $L/T1_train.log.pid) 2>/dev/null; do sleep 20; done
/tmp/s22/cpu/timed.sh $L/T1_trace_normal.log python /tmp/s22/cpu/trace.py $R 49 400 /tmp/s22/cpu/T1_trace_normal.npz normal
python /tmp/s22/cpu/summ.py /tmp/s22/cpu/T1_trace_normal.npz > /tmp/s22/cpu/T1_trace_normal.txt 2>&1
python /tmp/s22/cpu/analyze.py /tmp/s22/cpu/T1_trace_normal.npz >> /tmp/s22/cpu/T1_trace_normal.txt 2>&1
/tmp/s22/cpu/timed.sh $L/T1_trace_occl.log python /tmp/s22/cpu/trace.py $R 49 400 /tmp/s22/cpu/T1_trace_occl.npz occluded,occluded_no_touch
python /tmp/s22/cpu/summ.py /tmp/s22/cpu/T1_trace_occl.npz > /tmp/s22/cpu/T1_trace_occl.txt 2>&1
python /tmp/s22/cpu/analyze.py /tmp/s22/cpu/T1_trace_occl.npz >> /tmp/s22/cpu/T1_trace_occl.txt 2>&1
/tmp/s22/cpu/timed.sh $L/T1_eval.log python -m rgbs_jax.evaluate --run $R --conditions normal occluded occluded_no_touch
