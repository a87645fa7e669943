set -x
for lr in 1e-3 3e-4; do
  timeout 600 /work/venv/bin/python -m rgbs_jax.train --runs-dir /tmp/early_runs --set data.dataset=/tmp/fresh_runs/data/pick_place_64px.zarr --name early_lr$lr --seeds 1 2 --set optim.lr=$lr --set train.open_loop_every=25 --set train.open_loop_windows=64 --no-eval --no-export &
  pid=$!
  while sleep 10; do
    n=$(/work/venv/bin/python - <<PY
import csv,sys
try:
  rows=[r for r in csv.DictReader(open('/tmp/early_runs/early_lr${lr}_seed1/metrics.csv')) if r.get('val/encoder_alive_units_train')]
  print(int(float(rows[-1]['step'])) if rows else 0)
except Exception: print(0)
PY
)
    [ "$n" -ge 400 ] && break
    kill -0 $pid 2>/dev/null || break
  done
  kill $pid; wait $pid
done
