import json, sys
from rgbs_jax import config as C
out = {}
for p in C.PRESETS:
    for t in (*C.TASKS, "nope"):
        for h in (*C.HEADS, "nope"):
            out[f"{p} {t} {h}"] = C.preset_dict(p, t, h, "film")
print(json.dumps(out, indent=1, sort_keys=True))
