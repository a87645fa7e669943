"""Config layering, validation errors naming field and value, round trips, the train/ files."""

import glob
import json
import os

import pytest

from rgbs_jax import config as C

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_paper_preset_is_table6():
    dp = C.load_config("paper")
    assert (dp.optim.optimizer, dp.optim.lr, dp.optim.weight_decay) == ("adam", 1e-4, 1e-6)
    assert (dp.train.batch_size, dp.train.steps) == (64, 120_000)
    pc = dp.policy_config
    assert (pc.obs_horizon, pc.action_horizon, pc.n_action_steps) == (5, 24, 16)
    assert pc.head_config.down_dims == (512, 1024, 2048) and pc.head_config.num_train_timesteps == 100
    assert pc.fusion.image_size == (213, 213)  # 0.95 crop of 224
    act = C.load_config("paper", sets=["policy.head=act"])
    assert (act.optim.optimizer, act.optim.lr, act.optim.weight_decay) == ("adamw", 1e-5, 1e-4)
    assert (act.policy_config.action_horizon, act.policy_config.n_action_steps) == (16, 8)
    bc = C.load_config("paper", sets=["policy.head=bc_mlp"])
    assert (bc.optim.optimizer, bc.optim.lr, bc.optim.weight_decay) == ("adamw", 1e-4, 1e-4)
    assert bc.policy_config.action_horizon == 1


def test_cpu_preset_small():
    c = C.load_config("cpu")
    assert c.data.image_size == 64 and c.policy.size == "tiny" and c.train.steps <= 3000
    assert c.policy_config.fusion.resnet_width == 16 and c.eval.episodes is not None
    assert c.name.endswith("_cpu") and c.run_dir == os.path.join("runs", c.name)
    # the reach steered by the image (bench/raw/2026-12-18-cpu-session23/s23-cpu/NOTES.md)
    assert c.policy_config.fusion.last_stage == "layer3" and c.data.proprio_noise == 0.1
    assert C.load_config("cpu", sets=["policy.fusion=concat"]).policy_config.fusion.last_stage == "layer3"
    assert C.load_config("gpu").policy_config.fusion.last_stage == "layer4"


def test_round_trip_and_resolved_is_fixed_point():
    c = C.load_config("cpu", sets=["policy.fusion=concat", "saliency.shift=[3, -2]", "optim.grad_clip=1.0"])
    d = c.to_dict()
    json.dumps(d)
    c2 = C.TrainConfig.from_dict(json.loads(json.dumps(d)))
    assert c2.to_dict() == d
    assert c2.saliency.shift == (3, -2) and c2.policy_config == c.policy_config


def test_set_overrides_and_types():
    layer = C.parse_sets(
        [
            "train.steps=10",
            "policy.head=act",
            "eval.sampler=None",
            "data.crop_ratio=0.9",
            "policy.head_config.down_dims=[8, 16]",
            "x.flag=true",
        ]
    )
    assert layer == {
        "train": {"steps": 10},
        "policy": {"head": "act", "head_config": {"down_dims": [8, 16]}},
        "eval": {"sampler": None},
        "data": {"crop_ratio": 0.9},
        "x": {"flag": True},
    }
    with pytest.raises(ValueError, match="KEY=VALUE"):
        C.parse_sets(["train.steps"])
    # a bare `none` parses to None, which for data.augment is its choice "none"
    cfg = C.load_config(preset="cpu", sets=["data.augment=none", "data.erase_prob=0.25"])
    assert cfg.data.augment == "none" and cfg.data.augment_config().kind == "none"
    assert cfg.data.erase_prob == 0.25 and cfg.data.erase_fraction == 0.36


def test_file_layers(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text('preset = "cpu"\nname = "abc"\n[policy]\nhead = "bc_mlp"\n[train]\nsteps = 7\n')
    c = C.load_config(file=p, sets=["train.batch_size=8"])
    assert (c.name, c.preset, c.policy.head, c.train.steps, c.train.batch_size) == ("abc", "cpu", "bc_mlp", 7, 8)
    assert C.load_config("paper", file=p).preset == "paper"  # the flag wins over the file
    j = tmp_path / "y.json"
    j.write_text(json.dumps(c.to_dict()))
    assert C.load_config(file=j).to_dict() == c.to_dict()
    bad = tmp_path / "z.toml"
    bad.write_text("[train\n")
    with pytest.raises(ValueError, match="z.toml"):
        C.load_config(file=bad)
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        C.load_config(file=tmp_path / "nope.toml")


@pytest.mark.parametrize(
    "item, match",
    [
        ("train.steps=0", r"train\.steps.*train\.steps=0"),
        ("train.batch_size=2.5", r"train\.batch_size=2\.5"),
        ("optim.lr=-1", r"optim\.lr=-1"),
        ("optim.optimizer=sgd", r"optim\.optimizer='sgd'"),
        ("optim.ema_decay=1.0", r"optim\.ema_decay=1\.0"),
        ("policy.head=foo", r"policy\.head='foo'"),
        ("policy.fusion=bar", r"policy\.fusion='bar'"),
        ("task=cube_lift", r"task='cube_lift'"),
        ("data.image_size=8", r"data\.image_size=8"),
        ("data.augment=flip", r"data\.augment='flip'"),
        ('eval.conditions=["normal","dark"]', r"eval\.conditions"),
        ("saliency.mode=x", r"saliency.*'x'"),
        ("saliency.sigma_min=-1", r"sigma_min.*-1"),
        ("train.best_by=success", r"train\.eval_every=0"),
        ("foo.bar=1", r"unknown config field.*foo"),
        ("train.stpes=3", r"train\.stpes"),
        ("policy.head_config.down_dimz=[8]", r"down_dimz"),
        ("policy.fusion_config.image_size=[40,40]", r"image_size"),
        ("name=a/b", r"name='a/b'"),
        ("data.proprio_noise=-0.1", r"data\.proprio_noise=-0\.1"),
        ("data.erase_prob=1.5", r"data\.erase_prob=1\.5"),
        ("data.erase_fraction=0", r"data\.erase_fraction=0"),
        ("data.proprio_min_range=-1", r"data\.proprio_min_range=-1"),
        ("data.tactile_min_range=nan", r"data\.tactile_min_range"),
        ("data.val_episodes=-1", r"data\.val_episodes=-1"),
        ("data.collect_steps=0", r"data\.collect_steps=0"),
        ("train.open_loop_every=-5", r"train\.open_loop_every=-5"),
        ("train.open_loop_windows=0", r"train\.open_loop_windows=0"),
    ],
)
def test_bad_values_name_field_and_value(item, match):
    with pytest.raises((ValueError, TypeError), match=match):
        C.load_config("cpu", sets=[item])


def test_train_dir_files_all_load():
    files = sorted(glob.glob(os.path.join(REPO, "train", "*.toml")))
    assert files, "train/ holds the experiment configs"
    names = set()
    for f in files:
        c = C.load_config(file=f)
        names.add(c.name)
    # Table 1: 3 tasks x 3 heads x 6 fusions, each row reachable from a base file with fusion as an axis.
    bases = [f for f in files if not os.path.basename(f).startswith("cpu")]
    tasks_heads = {(C.load_config(file=f).task, C.load_config(file=f).policy.head) for f in bases}
    assert tasks_heads == {(t, h) for t in C.TASKS for h in C.HEADS}


def test_presets_hold_out_an_episode_and_measure_open_loop():
    for preset in C.PRESETS:
        c = C.load_config(preset)
        assert c.data.val_episodes == 1 and c.train.open_loop_every > 0
        assert c.policy_config.fusion.norm == "group"  # random init: GroupNorm, not frozen BatchNorm
    assert C.load_config("cpu").eval.states == "demo_range"
    assert C.load_config("gpu").eval.episodes is None  # all 121 states


def test_config_written_before_new_fields_still_resumes():
    """A run's stored config from before the networks' dtype fields (or conv1d, sampler_unroll)
    existed compares equal to today's resolution of the same experiment (config.resolve_stored)."""
    cfg = C.load_config("gpu")
    old = cfg.to_dict()
    old["policy"].pop("dtype")
    for k in ("dtype", "conv1d", "sampler_unroll"):
        old["policy"]["head_config"].pop(k)
    old["policy"]["fusion_config"].pop("dtype")
    assert C.config_diffs(old, cfg.to_dict())  # compared raw, they differ
    assert C.config_diffs(C.resolve_stored(old), cfg.to_dict()) == []
    changed = cfg.to_dict()
    changed["optim"]["lr"] = 1.0
    assert C.config_diffs(C.resolve_stored(changed), cfg.to_dict())  # a real change still shows


def test_config_name_lists_are_the_registries():
    """config states the head, fusion and dtype names (reading a config must not import the
    networks): they are their registries'; the task and evaluation-state names come from their
    registries directly."""
    from envs.tasks import TASKS
    from envs.tasks.base import EVAL_STATE_SETS
    from rgbs_jax.models.fusion import list_fusions
    from rgbs_jax.models.heads import head_names
    from rgbs_jax.models.precision import DTYPES

    assert C.HEADS == head_names()
    assert C.FUSIONS == tuple(list_fusions()) and C.DTYPES == DTYPES
    assert C.TASKS == tuple(TASKS) and C.EVAL_STATES == EVAL_STATE_SETS


@pytest.mark.parametrize("preset", ["cpu", "gpu"])
def test_act_and_bc_mlp_presets_chunk_and_an_act_run_stored_before_temporal_ensembling_resumes(preset):
    """The session-20 recipes: ACT and BC-MLP predict chunks of 16 and execute 8 (T_o 1), ACT's
    gradient is clipped; a stored ACT run from before `temporal_ensemble_coeff` and
    `position_init_std` existed is the same experiment as today's resolution of its config."""
    act = C.load_config(preset, sets=["policy.head=act"])
    bc = C.load_config(preset, sets=["policy.head=bc_mlp"])
    for c in (act, bc):
        pc = c.policy_config
        assert (pc.obs_horizon, pc.action_horizon, pc.n_action_steps) == (1, 16, 8)
    assert act.optim.grad_clip == 1.0 and act.policy_config.head_config.temporal_ensemble_coeff is None
    assert act.optim.lr == {"cpu": 1e-3, "gpu": 3e-4}[preset] == bc.optim.lr
    old = act.to_dict()
    for k in ("temporal_ensemble_coeff", "position_init_std", "decoder_input"):
        old["policy"]["head_config"].pop(k)
    assert C.config_diffs(C.resolve_stored(old), act.to_dict()) == []
    old = bc.to_dict()  # a BC-MLP run from before its temporal_ensemble_coeff
    old["policy"]["head_config"].pop("temporal_ensemble_coeff")
    assert C.config_diffs(C.resolve_stored(old), bc.to_dict()) == []


def test_presets_are_named_typed_configs_whose_fields_survive_the_layers():
    """Every registered preset, for every task and head, is a `Preset` of the section configs;
    its layer holds only the fields it sets (none at its class's default), and the config the
    CLI resolves from it holds each of them (the preset's head and fusion config fields over the
    size's and the fusion's)."""
    from rgbs_jax.models import heads

    assert tuple(C.PRESET_REGISTRY) == C.PRESETS
    for preset in C.PRESETS:
        for task in C.TASKS:
            for head in C.HEADS:
                p = C.get_preset(preset, task, head)
                assert isinstance(p, C.Preset) and isinstance(p.policy, C.PolicyPreset)
                hc = p.policy.head_config
                assert hc is None or type(hc) is heads.head_class(head).config_cls
                layer = p.layer()
                for sec in ("data", "optim", "train", "eval"):
                    cls = type(getattr(p, sec))
                    assert all(v != getattr(cls(), k) for k, v in layer.get(sec, {}).items()), (preset, sec)
                cfg = C.load_config(preset, sets=[f"task={task}", f"policy.head={head}"])
                resolved = cfg.to_dict()
                for sec in ("data", "optim", "train", "eval"):
                    for k, v in layer.get(sec, {}).items():
                        assert resolved[sec][k] == v, (preset, task, head, sec, k)
                for k, v in layer["policy"].items():
                    want = resolved["policy"][k]
                    partial = k in ("head_config", "fusion_config")
                    assert (v.items() <= want.items()) if partial else want == v, (preset, k)
    with pytest.raises(ValueError, match=r"preset='tpu'"):
        C.get_preset("tpu")
    with pytest.raises(ValueError, match=r"policy\.size='huge'"):
        C.PolicyPreset("huge")


def test_presets_hold_their_documented_recipes():
    """The values docs/training.md's preset table and the preset docstrings state."""
    cpu = C.load_config("cpu").policy_config
    assert cpu.head_config.down_dims == (64, 128, 256) and cpu.head_config.prediction_type == "sample"
    assert (cpu.obs_horizon, cpu.action_horizon, cpu.n_action_steps, cpu.fusion.image_size) == (2, 16, 8, (61, 61))
    c = C.load_config("cpu")
    assert (c.optim.lr, c.train.steps, c.train.batch_size, c.data.num_demos, c.eval.episodes) == (
        1e-3,
        2000,
        16,
        23,
        49,
    )
    assert (c.eval.sampler, c.eval.num_inference_steps, c.eval.steps) == ("ddim", 10, 300)
    assert C.load_config("cpu", sets=["task=cube_push"]).eval.steps == 200
    assert C.load_config("cpu", sets=["policy.head=bc_mlp"]).policy_config.head_config.hidden_dims == (256, 256)
    g = C.load_config("gpu")
    assert g.policy_config.head_config.down_dims == (256, 512, 1024) and g.policy_config.obs_horizon == 2
    assert (g.data.image_size, g.data.num_demos, g.train.steps, g.optim.lr) == (96, 100, 5000, 3e-4)
    assert C.load_config("gpu", sets=["task=rotate_cross"]).eval.steps == 450
    # a --set over a preset's field wins; its head config fields apply over another size's
    over = C.load_config("cpu", sets=["policy.size=paper", "train.batch_size=4"])
    assert over.train.batch_size == 4 and over.policy_config.head_config.down_dims == (64, 128, 256)
    assert over.policy_config.fusion.resnet_width == 64 and over.policy_config.obs_horizon == 5


def test_policy_section_is_typed():
    """The policy section holds the `PolicyConfig` (typed head and fusion configs, no dicts of
    overrides); it writes the layer's fields and reads back equal; a section built directly is
    checked against the data's image size and its own dtype."""
    import dataclasses

    from rgbs_jax.models.diffusion import DiffusionConfig
    from rgbs_jax.models.fusion import FusionConfig
    from rgbs_jax.policy import PolicyConfig

    c = C.load_config("cpu", sets=["policy.dtype=bfloat16", "policy.fusion_config.feature_dim=24"])
    assert isinstance(c.policy.config, PolicyConfig) and c.policy_config is c.policy.config
    assert isinstance(c.policy_config.head_config, DiffusionConfig) and c.policy_config.head_config.dtype == "bfloat16"
    assert isinstance(c.policy_config.fusion, FusionConfig) and c.policy_config.fusion.feature_dim == 24
    assert (c.policy.head, c.policy.fusion, c.policy.size, c.policy.dtype) == ("dp", "rgbs", "tiny", "bfloat16")
    assert sorted(c.to_dict()["policy"]) == sorted(C._POLICY_FIELDS)
    assert C.TrainConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match=r"policy\.fusion_config\.image_size.*\(91, 91\), got \(61, 61\)"):
        dataclasses.replace(c, data=dataclasses.replace(c.data, image_size=96))
    with pytest.raises(ValueError, match=r"policy\.dtype='float32'"):
        C.PolicySection(config=c.policy_config, size="tiny", dtype="float32")


def test_committed_runs_stored_before_the_typed_config_load_with_their_values():
    """results/runs/*/config.json (written by session-18 code: no physics, dtype or expert fields)
    load into the typed config with every stored policy, data and train value, resolve to a fixed
    point, and are the same experiment as their resolution (what a resume checks)."""
    files = sorted(glob.glob(os.path.join(REPO, "results", "runs", "*", "config.json")))
    assert files
    for f in files:
        with open(f) as fh:
            raw = json.load(fh)
        cfg = C.TrainConfig.from_dict(C.resolve_stored(raw))
        new = cfg.to_dict()
        assert C.TrainConfig.from_dict(new).to_dict() == new and C.config_diffs(C.resolve_stored(raw), new) == []
        for sec in ("data", "train"):
            assert raw[sec].items() <= new[sec].items(), (f, sec)
        for k, v in raw["policy"].items():
            assert (v.items() <= new["policy"][k].items()) if isinstance(v, dict) else new["policy"][k] == v, (f, k)
        assert cfg.policy_config.fusion.name == raw["policy"]["fusion"]
