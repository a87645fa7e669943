"""Compares two metrics.csv files column by column, as strings (bit-identical floats print the
same repr), except the timing column train/steps_per_s. Prints the verdict."""
import csv, sys

def rows(p):
    with open(p) as f:
        return list(csv.DictReader(f))

a, b = rows(sys.argv[1]), rows(sys.argv[2])
skip = {"train/steps_per_s"}
assert len(a) == len(b), (len(a), len(b))
cols = [c for c in a[0] if c not in skip]
assert cols == [c for c in b[0] if c not in skip], (list(a[0]), list(b[0]))
diff = [(r["step"], c, r[c], s[c]) for r, s in zip(a, b) for c in cols if r[c] != s[c]]
print(f"{len(a)} rows x {len(cols)} columns compared (all but {sorted(skip)}): "
      + ("IDENTICAL" if not diff else f"{len(diff)} DIFFER, first: {diff[:5]}"))
sys.exit(1 if diff else 0)
