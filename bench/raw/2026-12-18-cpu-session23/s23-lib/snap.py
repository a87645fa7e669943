"""Dump every config the CLI / tables / stored runs resolve to, for a before/after diff."""
import contextlib, glob, io, json, os, sys, traceback
from rgbs_jax import config as C
from rgbs_jax import tables as TB
from rgbs_jax.training import cli

out = sys.argv[1]
os.makedirs(out, exist_ok=True)

def dump(name, fn):
    try:
        r = fn()
        text = r if isinstance(r, str) else r.to_json() + "\n--- policy_config\n" + r.policy_config.to_json()
    except Exception as e:  # noqa: BLE001
        text = f"ERROR {type(e).__name__}: {e}"
    with open(os.path.join(out, name.replace("/", "_")), "w") as f:
        f.write(text + "\n")

for preset in C.PRESETS:
    for task in C.TASKS:
        for head in C.HEADS:
            for fusion in C.FUSIONS:
                sets = [f"task={task}", f"policy.head={head}", f"policy.fusion={fusion}"]
                dump(f"grid_{preset}_{task}_{head}_{fusion}", lambda: C.load_config(preset, sets=sets))
SETS = [
    ["policy.fusion_config.rgb_init=pretrained:/x/y"],
    ["policy.fusion_config.rgb_init=bogus"],
    ["policy.fusion_config.pretrained=imagenet"],
    ["policy.fusion_config.pretrained=imagenet", "policy.fusion_config.norm=group"],
    ["policy.fusion_config.image_size=[40,40]"],
    ["policy.fusion_config.image_size=[61,61]"],
    ["policy.fusion_config.name=vision"],
    ["policy.fusion_config.feature_dim=24"],
    ["policy.fusion_config.resnet_width=-1"],
    ["policy.fusion_config.bogus=1"],
    ["policy.head_config.down_dimz=[8]"],
    ["policy.head_config.down_dims=[8, 16]"],
    ["policy.head_config.down_dims=[32, 64, 128]"],
    ["policy.head_config.horizon=12"],
    ["policy.head_config.horizon=16"],
    ["policy.action_horizon=24"],
    ["policy.action_horizon=24", "policy.head_config.horizon=24"],
    ["policy.action_horizon=4"],
    ["policy.obs_horizon=3"],
    ["policy.n_action_steps=0"],
    ["policy.size=paper"],
    ["policy.size=tiny"],
    ["policy.size=huge"],
    ["policy.head=act", "policy.size=paper"],
    ["policy.head=act", "policy.size=tiny"],
    ["policy.head=bc_mlp", "policy.size=paper"],
    ["policy.head=act", "policy.head_config.temporal_ensemble_coeff=0.01"],
    ["policy.head=act", "policy.head_config.down_dims=[8]"],
    ["policy.head=bc_mlp", "policy.head_config.hidden_dims=[64, 32]"],
    ["policy.head=nope"],
    ["policy.fusion=nope"],
    ["policy.dtype=bfloat16"],
    ["policy.dtype=float16"],
    ["policy.dtype=bfloat16", "policy.head_config.dtype=float32"],
    ["policy.dtype=bfloat16", "policy.fusion_config.dtype=bfloat16"],
    ["policy.fusion_config.dtype=bfloat16"],
    ["policy.head_config.dtype=bfloat16"],
    ["policy.head_config.sampler=ddim", "policy.head_config.num_inference_steps=7"],
    ["policy.head_config.inference_weights=int8"],
    ["policy.head_config=3"],
    ["policy.fusion_config=3"],
    ["policy=3"],
    ["policy.bogus=1"],
    ["data.image_size=96"],
    ["data.image_size=96", "policy.fusion_config.image_size=[91,91]"],
    ["data.augment=none"],
    ["data.augment=shift"],
    ["data.crop_ratio=0.5"],
    ["optim.lr=0.5", "policy.head=act"],
    ["optim.lr=-1"],
    ["train.steps=0"],
    ["eval.conditions=[\"normal\",\"occluded_no_touch\"]"],
    ["policy.fusion=clip", "train.clip_pretrain_steps=0"],
    ["task=cube_push", "policy.head=act"],
    ["preset=gpu"],
    ["preset=nope"],
    ["task=nope"],
    ["policy.head=act", "policy.size=tiny", "policy.obs_horizon=2"],
    ["policy.head_config.prediction_type=epsilon"],
    ["policy.action_horizon=32", "policy.head_config.down_dims=[16, 32]"],
]
for preset in C.PRESETS:
    for i, sets in enumerate(SETS):
        dump(f"set_{preset}_{i:02d}", lambda: C.load_config(preset, sets=sets))
for path in sorted(glob.glob("train/*.toml")):
    for preset in (None, *C.PRESETS):
        dump(f"file_{preset}_{os.path.basename(path)}", lambda: C.load_config(preset, file=path))
stored = sorted(set(glob.glob("/tmp/s22/**/config.json", recursive=True) + glob.glob("/work/main/results/runs/*/config.json") + glob.glob("/tmp/s23/*/runs/*/config.json")))
if os.path.exists("/tmp/s23/lib/stored.txt"):
    stored = open("/tmp/s23/lib/stored.txt").read().split()
else:
    open("/tmp/s23/lib/stored.txt", "w").write("\n".join(stored))
for path in stored:
    i = path.replace("/", "_")
    d = json.load(open(path))
    dump(f"stored_{i}_resolved", lambda: json.dumps(C.resolve_stored(d), indent=1, sort_keys=True))
    dump(f"stored_{i}_from_dict", lambda: C.TrainConfig.from_dict(d))
    dump(f"stored_{i}_diffs", lambda: "\n".join(C.config_diffs(C.resolve_stored(d), C.TrainConfig.from_dict(C.resolve_stored(d)).to_dict())))
    dump(f"stored_{i}_roundtrip", lambda: C.TrainConfig.from_dict(C.TrainConfig.from_dict(C.resolve_stored(d)).to_dict()))
for preset in C.PRESETS:
    for table in TB.TABLES:
        for j, cell in enumerate(TB.table_cells(table)):
            dump(f"cell_{preset}_{table}_{j:02d}", lambda: TB.cell_config(cell, preset, "/r"))
CLI = [
    ["--preset", "cpu"], ["--preset", "gpu"], ["--preset", "paper"], [],
    ["--preset", "cpu", "--set", "policy.fusion_config.rgb_init=pretrained:/x"],
    ["--preset", "cpu", "--set", "policy.fusion_config.rgb_init=bad"],
    ["--preset", "gpu", "--set", "policy.head=act", "--set", "policy.head_config.n_heads=4"],
    ["--preset", "cpu", "--set", "policy.head_config.down_dims=[1,-2]"],
    ["--config", "train/pick_place_act.toml", "--set", "policy.dtype=bfloat16"],
    ["--preset", "cpu", "--steps", "7", "--name", "x"],
]
for i, argv in enumerate(CLI):
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = cli.main([*argv, "--print-config"])
    dump(f"cli_{i:02d}", lambda: f"rc={rc}\n{o.getvalue()}\nstderr:\n{e.getvalue()}")
print(len(os.listdir(out)), "files,", len(stored), "stored configs")
