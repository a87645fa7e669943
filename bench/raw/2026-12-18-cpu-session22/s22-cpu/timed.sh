#!/bin/bash
# timed.sh LOG cmd...: runs cmd (niced), prefixes each output line with wall seconds since start and
# the process tree's CPU seconds (utime+stime of the child and its reaped children, from /proc).
LOG=$1; shift
T0=$(date +%s.%N)
( nice -n 10 "$@" 2>&1 & echo $! > $LOG.pid; wait ) | python3 -u -c '
import sys, time, os
t0 = float(sys.argv[1]); pidf = sys.argv[2]
tck = os.sysconf("SC_CLK_TCK")
def cpu():
    try:
        pid = open(pidf).read().strip()
        f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12]) + int(f[13]) + int(f[14])) / tck
    except Exception:
        return float("nan")
last = 0.0
for line in sys.stdin:
    c = cpu(); last = c if c == c else last
    sys.stdout.write(f"[{time.time()-t0:8.1f}s cpu {last:8.1f}s] {line}"); sys.stdout.flush()
' $T0 $LOG.pid > $LOG
echo "[done $(python3 -c "import time;print(round(time.time()-$T0,1))")s]" >> $LOG
