"""The exported functions of two artifacts (before / after) compared as programs: their
StableHLO text with the source locations removed (the trees lie at different paths, and export.py's
line numbers moved, so the serialized bytes differ by their debug locations only), and their
outputs on one random observation, bit for bit."""

import re
import sys
import zipfile

import jax
import numpy as np

from rgbs_jax.runtime import artifact as art
from rgbs_jax.runtime.policy import _as_input_dtypes


def program(exp) -> str:
    text = exp.mlir_module()
    text = re.sub(r"\s*loc\([^()]*(\([^()]*\)[^()]*)*\)", "", text)
    return "\n".join(line for line in text.splitlines() if not line.startswith("#loc"))


def outputs(path, member):
    manifest, members = art.read_artifact(path)
    exp = jax.export.deserialize(bytearray(members[member]))
    arrays = art.load_npz(members[art.PARAMS])
    weights = _as_input_dtypes(exp, {k: v for k, v in arrays.items() if k.startswith("params/")})
    norm = {k: v for k, v in arrays.items() if k.startswith("norm/")}
    spec = manifest["inputs"]["obs"]
    rs = np.random.default_rng(0)
    obs = {"rgb": rs.integers(0, 256, spec["rgb"]["shape"], dtype=np.uint8),
           "joints": rs.normal(0, 0.2, spec["joints"]["shape"]).astype(np.float32),
           "tactile": rs.uniform(0, 3, spec["tactile"]["shape"]).astype(np.float32),
           "K": np.tile(np.array([[40.0, 0, 24], [0, 40, 24], [0, 0, 1]], np.float32), (2, 1, 1)),
           "R": np.tile(np.eye(3, dtype=np.float32), (2, 1, 1)),
           "t": np.array([[0, 0, 1.0], [0.05, 0, 1.0]], np.float32)}
    key = np.array([0, 7], np.uint32)
    return program(exp), {k: np.asarray(v) for k, v in exp.call(weights, norm, obs, key).items()}


def main(a, b):
    bad = 0
    for name in ("plain.rgbs", "fast.rgbs"):
        with zipfile.ZipFile(f"{a}/{name}") as z:
            fns = sorted(n for n in z.namelist() if n.endswith(".jaxexport"))
        for member in fns:
            ea = jax.export.deserialize(bytearray(art.read_artifact(f"{a}/{name}")[1][member]))
            eb = jax.export.deserialize(bytearray(art.read_artifact(f"{b}/{name}")[1][member]))
            same = program(ea) == program(eb)
            bad += not same
            print(f"{name}/{member}: StableHLO without locations {'equal' if same else 'DIFFERENT'}")
        pa, oa = outputs(f"{a}/{name}", "policy_force.jaxexport")
        pb, ob = outputs(f"{b}/{name}", "policy_force.jaxexport")
        for k in oa:
            same = np.array_equal(oa[k], ob[k])
            bad += not same
            print(f"{name}/policy_force {k}: {'bit-identical' if same else 'DIFFERENT'} "
                  f"(shape {oa[k].shape}, |x| max {np.abs(oa[k]).max():.4g})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
