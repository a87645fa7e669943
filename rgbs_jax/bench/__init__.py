"""Benchmarks (not tests): each prints a ratio against a baseline measured in the same run.

    python -m rgbs_jax.bench.sim        physics and env steps/s vs MuJoCo C
    python -m rgbs_jax.bench.saliency   saliency maps/s vs the dense renderer (and tactile cost)
    python -m rgbs_jax.bench.tactile    tactile simulation cost vs NumPy
    python -m rgbs_jax.bench.data       dataset sampling / writing vs host baselines
    python -m rgbs_jax.bench.train      training steps/s (MFU), evaluation env-steps/s, DP latency
    python -m rgbs_jax.bench.inference  DP chunk latency at batch 1 vs the memory floor, per dtype
    python -m rgbs_jax.bench.precision  bfloat16 vs float32 loss curves on a real dataset
    python -m rgbs_jax.bench.runtime    the exported policy's latency vs in-process jit
    python -m rgbs_jax.bench.conv       the CPU convolution lowering vs XLA's

Probes (what a trained policy or the simulator does, not how fast):

    python -m rgbs_jax.bench.occlusion         what the occluded evaluation hides before the first touch
    python -m rgbs_jax.bench.saliency_readout  whether a trunk can read the saliency maps (blob read-out)

GPU results, with the card, go to bench/RESULTS.md; `bash bench/gpu_suite.sh` runs them there.
"""

import statistics as _statistics
import time as _time


def median_ms(fn, runs: int) -> float:
    """Median wall time (ms) of `fn()` over `runs` calls after one warm-up call (which compiles);
    `fn` returns arrays to block on."""
    import jax

    jax.block_until_ready(fn())
    times = []
    for _ in range(runs):
        t0 = _time.perf_counter()
        jax.block_until_ready(fn())
        times.append(1000 * (_time.perf_counter() - t0))
    return _statistics.median(times)
