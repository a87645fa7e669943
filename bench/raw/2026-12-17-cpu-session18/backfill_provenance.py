"""Session 18: the CPU-preset runs of Tables 3 and 4 that were trained by hand (sessions 13-14,
before `python -m rgbs_jax.train` recorded provenance) get a "train" entry with the command that
bench/RESULTS.md records for them, marked as recorded afterwards. Runs that have one are left alone."""
import sys

from rgbs_jax import provenance

RUNS = sys.argv[1] if len(sys.argv) > 1 else "/tmp/fresh_runs"
BY_HAND = {
    "pick_place_dp_rgbs_cpu": ("python -m rgbs_jax.train --seeds 1 2 --runs-dir /tmp/fresh_runs --no-progress",
                               "bench/RESULTS.md, session 13"),
    "pick_place_dp_rgbs_binary_cpu": ("python -m rgbs_jax.train --seeds 1 2 --set saliency.mode=binary "
                                      "--set name=pick_place_dp_rgbs_binary_cpu --runs-dir /tmp/fresh_runs",
                                      "bench/RESULTS.md, session 14; --runs-dir: where the runs are"),
}
for name, (command, where) in BY_HAND.items():
    for seed in (1, 2):
        run = f"{RUNS}/{name}_seed{seed}"
        if "train" in provenance.read(run):
            print(f"{run}: has a train entry, left alone")
            continue
        provenance.record([run], "train", {"command": command, "commit": "unknown", "device": "cpu: cpu x 1",
                                           "note": f"recorded afterwards from {where}"})
        print(f"{run}: train entry from {where}")
