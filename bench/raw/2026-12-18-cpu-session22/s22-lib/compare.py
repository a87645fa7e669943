"""Compares two parity.sh output trees: every results.json (the timings and provenance aside)
must be equal, and the two artifacts' manifests (checksum, file hashes and jax version aside)
and members byte for byte. Prints what differs; exit status 1 if anything does."""

import json
import pathlib
import sys
import zipfile

TIMING = {"compile_s", "run_s", "env_steps_per_s", "provenance", "checkpoint", "evaluated_with"}


def results(root):
    out = {}
    for p in sorted(pathlib.Path(root).glob("p_seed*/eval*/results.json")):
        d = json.loads(p.read_text())
        out[str(p.relative_to(root))] = {k: v for k, v in d.items() if k not in TIMING}
    return out


def artifact(path):
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def main(a, b):
    bad = 0
    ra, rb = results(a), results(b)
    if sorted(ra) != sorted(rb):
        print("results.json files differ:", sorted(ra), sorted(rb))
        bad += 1
    for k in sorted(set(ra) & set(rb)):
        same = ra[k] == rb[k]
        print(f"{k}: {'equal' if same else 'DIFFERENT'} ({len(ra[k]['episodes'])} episodes, success {ra[k]['success']})")
        if not same:
            bad += 1
            for f in sorted(set(ra[k]) | set(rb[k])):
                if ra[k].get(f) != rb[k].get(f):
                    print(f"  {f}: {ra[k].get(f)!r:.300} vs {rb[k].get(f)!r:.300}")
    for name in ("plain.rgbs", "fast.rgbs"):
        ma, mb = artifact(pathlib.Path(a) / name), artifact(pathlib.Path(b) / name)
        for member in sorted(set(ma) | set(mb)):
            x, y = ma.get(member), mb.get(member)
            if member.endswith(".json"):
                x, y = (None if v is None else json.loads(v) for v in (x, y))
                for v in (x, y):
                    if isinstance(v, dict):
                        for key in ("checksum", "files", "checkpoint"):
                            v.pop(key, None)
            same = x == y
            bad += not same
            print(f"{name}/{member}: {'equal' if same else 'DIFFERENT'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
