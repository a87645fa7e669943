"""Child process for the crash tests: appends episodes, possibly killing itself at a file write.

usage: crash_writer_child.py PATH NUM_SEEDS CHUNK_BYTES [KILL_AT MODE]
  Appends seeds 0..NUM_SEEDS-1 that are not committed yet (a resuming collector). With KILL_AT = k,
  SIGKILLs itself at the k-th atomic file write (counted from opening the writer, which writes
  nothing unless it creates or repairs the store): MODE "before" (the
  file is not written), "torn" (half of the temp file is written, then kill), "after" (written).
  Prints "open_writes <n>" after opening and "writes <n>" per appended episode.
"""

import os
import signal
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from rgbs_data_testutil import episode_length, make_episode, tiny_schema  # noqa: E402

from rgbs_jax.data import storage  # noqa: E402


def main():
    path, num_seeds, chunk_bytes = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    kill_at = int(sys.argv[4]) if len(sys.argv) > 4 else None
    mode = sys.argv[5] if len(sys.argv) > 5 else "before"
    count, lock = [0], threading.Lock()
    real_write = storage._write_file_atomic

    def counting_write(p, data):
        with lock:  # zarr writes chunks from several threads
            count[0] += 1
            n = count[0]
        if n == kill_at:
            if mode == "before":
                os.kill(os.getpid(), signal.SIGKILL)
            elif mode == "torn":
                data = bytes(data)
                Path(p).parent.mkdir(parents=True, exist_ok=True)
                with open(Path(p).with_name(Path(p).name + ".torn" + storage._TMP_SUFFIX), "wb") as f:
                    f.write(data[: len(data) // 2])
                    f.flush()
                    os.fsync(f.fileno())
                os.kill(os.getpid(), signal.SIGKILL)
        real_write(p, data)
        if n == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)

    storage._write_file_atomic = counting_write
    writer = storage.DatasetWriter(path, tiny_schema(), {"collector": "test"}, chunk_bytes=chunk_bytes)
    print(f"open_writes {count[0]}", flush=True)
    print("ready", flush=True)
    for seed in range(num_seeds):
        if seed in writer.committed_seeds:
            continue
        before = count[0]
        writer.append_episode(*make_episode(seed, episode_length(seed)))
        print(f"writes {count[0] - before}", flush=True)
    print("done", flush=True)


if __name__ == "__main__":
    main()
