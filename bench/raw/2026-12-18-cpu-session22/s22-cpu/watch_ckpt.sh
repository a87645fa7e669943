#!/bin/bash
# trace T1's checkpoint STEP (normal, 49 demo-range states, 400 steps) as soon as it is written
cd /work/wt/s22-cpu; . /work/venv/bin/activate; export PYTHONPATH=$PWD
S=$1; D=/tmp/s22/cpu/runs/T1_d47/checkpoints/$S
while [ ! -d $D ] || [ -n "$(ls $D | grep -i tmp)" ]; do sleep 15; done
sleep 30
mkdir -p /tmp/s22/cpu/ck; cp -r $D /tmp/s22/cpu/ck/T1_$S   # keep=2 deletes it later
/tmp/s22/cpu/timed.sh /tmp/s22/cpu/logs/T1_trace_$S.log python /tmp/s22/cpu/trace.py /tmp/s22/cpu/ck/T1_$S 49 400 /tmp/s22/cpu/T1_trace_${S}_normal.npz normal
python /tmp/s22/cpu/summ.py /tmp/s22/cpu/T1_trace_${S}_normal.npz > /tmp/s22/cpu/T1_trace_${S}_normal.txt 2>&1
python /tmp/s22/cpu/analyze.py /tmp/s22/cpu/T1_trace_${S}_normal.npz >> /tmp/s22/cpu/T1_trace_${S}_normal.txt 2>&1
