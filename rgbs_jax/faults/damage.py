"""Damaged-file and full-disk trials (see the package docstring).

Each case copies a good file (or directory), damages one file, loads it the way the project does,
and classifies what happened: `refused` (an exception whose message names the damaged file),
`repaired` (loaded, and the result equals the undamaged one, the side file rewritten),
`harmless` (the damage did not change what loads, e.g. a flipped bit in JSON whitespace) or
`SILENT` (loaded, and something differs: the failure this suite exists to find). A refusal whose
message does not name the file is a failure too.
"""

from __future__ import annotations

import contextlib
import io
import json
import random
import resource
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

from rgbs_jax.faults import GroupResult, Outcome
from rgbs_jax.faults.workspace import Workspace

# -- ways to damage a file ------------------------------------------------------------------------


def truncate(path: Path, rng: random.Random, frac: float | None = None) -> str:
    data = path.read_bytes()
    n = int(len(data) * (rng.uniform(0.1, 0.9) if frac is None else frac))
    path.write_bytes(data[:n])
    return f"truncated to {n} of {len(data)} bytes"


def flip_bit(path: Path, rng: random.Random) -> str:
    data = bytearray(path.read_bytes())
    i, b = rng.randrange(len(data)), rng.randrange(8)
    data[i] ^= 1 << b
    path.write_bytes(bytes(data))
    return f"bit {b} of byte {i} of {len(data)} flipped"


def edit_json(path: Path, fn) -> str:
    d = json.loads(path.read_text())
    what = fn(d)
    path.write_text(json.dumps(d, indent=1))
    return what


def _largest(root: Path, under: str) -> Path:
    files = [p for p in (root / under).rglob("*") if p.is_file()]
    return max(files, key=lambda p: p.stat().st_size)


# -- classification -------------------------------------------------------------------------------


def classify(case: str, load, same, names: list[str], damage) -> Outcome:
    """Runs `damage()`, then `load()`; `same(result)` says whether the load equals the undamaged one."""
    how = damage()
    try:
        result = load()
    except Exception as e:  # noqa: BLE001  what is refused, and how, is the measurement
        msg = f"{type(e).__name__}: {e}"
        named = any(n in msg for n in names)
        return Outcome(case, named, f"{how}: refused{'' if named else ' WITHOUT naming ' + names[0]}: {msg[:300]}")
    if same(result):
        return Outcome(
            case,
            True,
            f"{how}: {'repaired' if getattr(result, 'repaired', False) else 'harmless'} "
            f"(loads equal to the undamaged file)",
        )
    return Outcome(case, False, f"{how}: SILENT: loaded and differs from the undamaged file")


class _Repaired:
    repaired = True

    def __init__(self, ok: bool):
        self.ok = ok


def _copied_cases(
    ws: Workspace, rng: random.Random, what: str, good_path: Path, cases, load_for, same, names_for
) -> list[Outcome]:
    """Each (case, target(copy) -> file, damage(file, rng)) on a fresh copy of `good_path`, loaded by
    load_for(copy)() and classified against `same`; names_for(copy, file): what a refusal must name."""
    out = []
    for i, (case, target, damage) in enumerate(cases):
        path = ws.root / "damaged" / f"{what}{i}"
        shutil.rmtree(path, ignore_errors=True)
        shutil.copytree(good_path, path)
        f = target(path)
        out.append(classify(f"{what}: {case}", load_for(path), same, names_for(path, f), lambda: damage(f, rng)))
        shutil.rmtree(path, ignore_errors=True)
    return out


# -- datasets -------------------------------------------------------------------------------------


def dataset_cases(ws: Workspace, rng: random.Random) -> list[Outcome]:
    from rgbs_jax.data.storage import load_dataset
    from rgbs_jax.faults.kills import _same_episode

    ws.ensure_reference_dataset()
    good = load_dataset(ws.reference_dataset)

    def same(ds):
        return (
            ds.num_episodes == good.num_episodes
            and ds.schema == good.schema
            and all(_same_episode(ds, i, good, i) for i in range(good.num_episodes))
        )

    def chunk(key):
        return lambda p: _largest(p, f"data/{key}/c")

    cases = [
        ("data/rgb chunk truncated", chunk("rgb"), truncate),
        ("data/rgb chunk bit flip", chunk("rgb"), flip_bit),
        ("data/action chunk bit flip", chunk("action"), flip_bit),
        ("data/tactile chunk emptied", chunk("tactile"), lambda p, r: truncate(p, r, 0.0)),
        ("data/proprio chunk deleted", chunk("proprio"), lambda p, r: p.unlink() or "chunk file deleted"),
        ("meta/episodes/K chunk bit flip", lambda p: _largest(p, "meta/episodes/K/c"), flip_bit),
        ("commit record bit flip", lambda p: p / "meta/commit/zarr.json", flip_bit),
        ("commit record truncated", lambda p: p / "meta/commit/zarr.json", truncate),
        ("root zarr.json bit flip", lambda p: p / "zarr.json", flip_bit),
        ("root zarr.json truncated", lambda p: p / "zarr.json", truncate),
        ("data/rgb/zarr.json bit flip", lambda p: p / "data/rgb/zarr.json", flip_bit),
        (
            "wrong format_version (99)",
            lambda p: p / "zarr.json",
            lambda f, r: edit_json(f, lambda d: d["attributes"].update(format_version=99) or "format_version 99"),
        ),
    ]
    return _copied_cases(
        ws,
        rng,
        "dataset",
        ws.reference_dataset,
        cases,
        lambda p: lambda: load_dataset(p),
        same,
        lambda p, f: [str(f.relative_to(p)), str(f.relative_to(p).parent), str(p)],
    )


# -- checkpoints ----------------------------------------------------------------------------------


def _same_variables(a, b) -> bool:
    import jax

    la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves_with_path(b)
    return [p for p, _ in la] == [p for p, _ in lb] and all(
        np.asarray(x).tobytes() == np.asarray(y).tobytes() for (_, x), (_, y) in zip(la, lb)
    )


def checkpoint_cases(ws: Workspace, rng: random.Random) -> list[Outcome]:
    from rgbs_jax import checkpoint as ckpt

    run = ws.ensure_run("whole")
    step_dir = run / "checkpoints" / str(ws.train_steps)
    good = ckpt.load_policy(step_dir)

    def same(lp):
        return (
            lp.step == good.step
            and lp.config == good.config
            and _same_variables(lp.variables, good.variables)
            and lp.normalizer.to_dict() == good.normalizer.to_dict()
        )

    def load_both(p):
        def go():
            lp = ckpt.load_policy(p)  # eval / export path (verifies the whole step)
            ckpt.verify(p)
            return lp

        return go

    cases = [
        ("ema_variables data file truncated", lambda p: _largest(p, "ema_variables"), truncate),
        ("ema_variables data file bit flip", lambda p: _largest(p, "ema_variables"), flip_bit),
        ("train_state data file bit flip", lambda p: _largest(p, "train_state"), flip_bit),
        ("meta/metadata truncated", lambda p: p / "meta/metadata", truncate),
        ("config/metadata bit flip", lambda p: p / "config/metadata", flip_bit),
        ("normalizer/metadata bit flip", lambda p: p / "normalizer/metadata", flip_bit),
        ("checksums.json bit flip", lambda p: p / ckpt.CHECKSUMS, flip_bit),
        (
            "checksums.json wrong format_version (3)",
            lambda p: p / ckpt.CHECKSUMS,
            lambda f, r: edit_json(f, lambda d: d.update(format_version=3) or "format_version 3"),
        ),
        (
            "meta/metadata edited (a valid step number)",
            lambda p: p / "meta/metadata",
            lambda f, r: edit_json(f, lambda d: d.update(step=d["step"] + 1) or "step + 1"),
        ),
    ]
    return _copied_cases(
        ws, rng, "checkpoint", step_dir, cases, load_both, same, lambda p, f: [str(f.relative_to(p)), str(f)]
    )


# -- run side files: config.json, normalizer.json (read when a run resumes) -----------------------


def side_file_cases(ws: Workspace, rng: random.Random) -> list[Outcome]:
    from rgbs_jax import checkpoint as ckpt
    from rgbs_jax import train as T
    from rgbs_jax.config import load_config

    run = ws.ensure_run("whole")
    step_dir = run / "checkpoints" / str(ws.train_steps)
    good_norm = ckpt.read_normalizer_dict(step_dir)
    out = []

    def resume(name):
        cfg = load_config(
            "cpu", None, [f"name={name}", f"runs_dir={ws.root / 'damaged'}", *ws.train_sets(ws.reference_dataset)]
        )

        def go():
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                T.train(cfg, run_eval=False, export=False, progress=False)
            d = ws.root / "damaged" / name
            norm = json.loads((d / "normalizer.json").read_text())
            conf = json.loads((d / "config.json").read_text())
            r = _Repaired(norm == good_norm and conf == cfg.to_dict())
            r.repaired = "warning" in buf.getvalue()  # reported and rewritten; else nothing read was wrong
            return r

        return go

    cases = [
        ("normalizer.json truncated", "normalizer.json", truncate),
        ("normalizer.json bit flip", "normalizer.json", flip_bit),
        (
            "normalizer.json wrong version (99)",
            "normalizer.json",
            lambda f, r: edit_json(f, lambda d: d.update(version=99) or "version 99"),
        ),
        ("config.json truncated", "config.json", truncate),
        ("config.json bit flip", "config.json", flip_bit),
        (
            "config.json of another version (unknown field)",
            "config.json",
            lambda f, r: edit_json(f, lambda d: d["train"].update(config_version=99) or "train.config_version 99"),
        ),
    ]
    for i, (case, rel, damage) in enumerate(cases):
        name = f"side{i}"
        path = ws.root / "damaged" / name
        shutil.rmtree(path, ignore_errors=True)
        shutil.copytree(run, path)
        f = path / rel
        out.append(classify(f"run resume: {case}", resume(name), lambda r: r.ok, [rel, str(f)], lambda: damage(f, rng)))
        shutil.rmtree(path, ignore_errors=True)
    return out


# -- calibration.json and policy.rgbs ---------------------------------------------------------------


def _calibration() -> dict:
    from rgbs_jax.runtime.calibration import calibration_dict, parse_calibration

    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.5]
    e = {
        "intrinsics": {
            "width": 96,
            "height": 72,
            "ppx": 47.5,
            "ppy": 35.5,
            "fx": 80.0,
            "fy": 80.0,
            "model": "none",
            "coeffs": [0, 0, 0, 0, 0],
        },
        "Tc_c2b": T.tolist(),
    }
    cams = parse_calibration({"cameras": {"front": e, "side": e}}, ("front", "side"))
    return calibration_dict(cams, model="none", seal=True)


def calibration_cases(ws: Workspace, rng: random.Random) -> list[Outcome]:
    from rgbs_jax.runtime.calibration import load_calibration

    good_file = ws.root / "calibration.json"
    good_file.write_text(json.dumps(_calibration(), indent=1))
    good = load_calibration(good_file, ("front", "side"))

    def same(c):
        return all(
            np.array_equal(c[n].K, good[n].K)
            and np.array_equal(c[n].camera_from_base, good[n].camera_from_base)
            and (c[n].width, c[n].height) == (good[n].width, good[n].height)
            for n in good
        )

    cases = (
        [("truncated", truncate)]
        + [(f"bit flip {k + 1}", flip_bit) for k in range(4)]
        + [
            (
                "another tool's format (OpenCV keys)",
                lambda f, r: (
                    f.write_text(
                        json.dumps({"camera_matrix": [[80, 0, 47.5], [0, 80, 35.5], [0, 0, 1]], "dist_coeffs": [0] * 5})
                    )
                    or "OpenCV keys"
                ),
            ),
        ]
    )
    out = []
    for i, (case, damage) in enumerate(cases):
        f = ws.root / "damaged" / f"calibration{i}.json"
        f.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(good_file, f)
        out.append(
            classify(
                f"calibration.json: {case}",
                lambda: load_calibration(f, ("front", "side")),
                same,
                [str(f)],
                lambda: damage(f, rng),
            )
        )
    return out


def _rewrite_manifest(path: Path, fn) -> str:
    """Rewrites the artifact's manifest through fn with a recomputed checksum (a valid other version)."""
    from rgbs_jax.runtime import artifact as art

    with zipfile.ZipFile(path) as z:
        data = {n: z.read(n) for n in z.namelist()}
    m = json.loads(data.pop(art.MANIFEST))
    what = fn(m)
    m["checksum"] = art.sha256(art._canonical(m))  # pylint: disable=protected-access
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(art.MANIFEST, json.dumps(m))
        for n, b in data.items():
            z.writestr(n, b)
    return what


def artifact_cases(ws: Workspace, rng: random.Random) -> list[Outcome]:
    from rgbs_jax.runtime import artifact as art

    run = ws.ensure_run("artifact", steps=ws.save_every, export=True)
    good_path = run / "policy.rgbs"
    good = art.read_artifact(good_path)

    def same(r):
        return r[0] == good[0] and r[1] == good[1]

    cases = (
        [("truncated", truncate), ("emptied", lambda f, r: truncate(f, r, 0.0))]
        + [(f"bit flip {k + 1}", flip_bit) for k in range(4)]
        + [
            (
                "wrong schema_version (2)",
                lambda f, r: _rewrite_manifest(f, lambda m: m.update(schema_version=2) or "schema_version 2"),
            ),
            ("another format", lambda f, r: _rewrite_manifest(f, lambda m: m.update(format="other") or "format other")),
        ]
    )
    out = []
    for i, (case, damage) in enumerate(cases):
        f = ws.root / "damaged" / f"policy{i}.rgbs"
        f.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(good_path, f)
        out.append(
            classify(f"policy.rgbs: {case}", lambda: art.read_artifact(f), same, [str(f)], lambda: damage(f, rng))
        )
    return out


# -- a full disk: writes that hit RLIMIT_FSIZE leave the previous state loadable --------------------


def _limited(nbytes: int):
    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG errors instead of a signal
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    return pre


def full_disk_cases(ws: Workspace, rng: random.Random) -> list[Outcome]:
    from rgbs_jax import checkpoint as ckpt
    from rgbs_jax.data.storage import load_dataset
    from rgbs_jax.faults.kills import _same_episode
    from rgbs_jax.runtime import artifact as art

    out = []
    # 1. a checkpoint save: resume the finished run for one more save interval under a limit that
    # lets the small side files through and stops the checkpoint's array data
    run = ws.ensure_run("whole")
    path = ws.root / "damaged" / "fulldisk_run"
    shutil.rmtree(path, ignore_errors=True)
    shutil.copytree(run, path)
    step_dir = path / "checkpoints" / str(ws.train_steps)
    big = max(p.stat().st_size for p in step_dir.rglob("*") if p.is_file())
    small = max(p.stat().st_size for p in path.rglob("*") if p.is_file() and "checkpoints" not in p.parts)
    limit = max(small + (1 << 16), big // 4)
    good = ckpt.load_policy(step_dir)
    cmd = ws.train_cmd("fulldisk_run", ws.reference_dataset, ws.train_steps + ws.save_every)
    cmd[cmd.index("--runs-dir") + 1] = str(path.parent)
    p = subprocess.run(cmd, env=ws.env(), capture_output=True, text=True, timeout=1800, preexec_fn=_limited(limit))
    latest = ckpt.latest_step(path)
    try:
        lp = ckpt.load_policy(path)
        ok = p.returncode != 0 and latest == ws.train_steps and _same_variables(lp.variables, good.variables)
        detail = (
            f"save under a {limit} B file limit (largest checkpoint file {big} B): exit {p.returncode}, "
            f"latest step {latest}, it loads equal to before"
        )
    except Exception as e:  # noqa: BLE001
        ok, detail = False, f"after the failed save the run does not load: {type(e).__name__}: {e}"
    out.append(Outcome("full disk: checkpoint save", ok, detail))
    # 2. dataset appends: two more episodes under a limit below one chunk
    ws.ensure_reference_dataset()
    ref = load_dataset(ws.reference_dataset)
    ds_path = ws.root / "damaged" / "fulldisk.zarr"
    shutil.rmtree(ds_path, ignore_errors=True)
    shutil.copytree(ws.reference_dataset, ds_path)
    p = subprocess.run(
        ws.collect_cmd(ds_path, ws.episodes + 2),
        env=ws.env(),
        capture_output=True,
        text=True,
        timeout=1800,
        preexec_fn=_limited(2048),
    )
    try:
        ds = load_dataset(ds_path)
        ok = (
            p.returncode != 0
            and ds.num_episodes == ref.num_episodes
            and all(_same_episode(ds, i, ref, i) for i in range(ref.num_episodes))
        )
        detail = f"append under a 2048 B file limit: exit {p.returncode}, {ds.num_episodes} episodes load intact"
    except Exception as e:  # noqa: BLE001
        ok, detail = False, f"after the failed append the store does not load: {type(e).__name__}: {e}"
    out.append(Outcome("full disk: dataset append", ok, detail))
    # 3. export over an existing artifact
    arun = ws.ensure_run("artifact", steps=ws.save_every, export=True)
    apath = ws.root / "damaged" / "fulldisk_artifact"
    shutil.rmtree(apath, ignore_errors=True)
    shutil.copytree(arun, apath)
    before = (apath / "policy.rgbs").read_bytes()
    p = subprocess.run(
        [sys.executable, "-m", "rgbs_jax.export", str(apath)],
        env=ws.env(),
        capture_output=True,
        text=True,
        timeout=1800,
        preexec_fn=_limited(len(before) // 2),
    )
    after = (apath / "policy.rgbs").read_bytes()
    try:
        art.read_artifact(apath / "policy.rgbs")
        loads = True
    except Exception:  # noqa: BLE001
        loads = False
    stray = [q.name for q in apath.iterdir() if q.name.startswith(".tmp-")]
    out.append(
        Outcome(
            "full disk: export over policy.rgbs",
            p.returncode != 0 and after == before and loads and not stray,
            f"export under a {len(before) // 2} B limit: exit {p.returncode}, old "
            f"artifact {'unchanged' if after == before else 'CHANGED'}, temp files left {stray}",
        )
    )
    # 4. a JSON side file (config.json / normalizer.json / results.json are written this way)
    jpath = ws.root / "damaged" / "side.json"
    ckpt.write_json_atomic(jpath, {"a": 1})
    code = (
        "import sys, resource, signal; from rgbs_jax import checkpoint as c; "
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
        "resource.setrlimit(resource.RLIMIT_FSIZE, (64, resource.getrlimit(resource.RLIMIT_FSIZE)[1])); "
        f"c.write_json_atomic({str(jpath)!r}, {{'a': list(range(1000))}})"
    )
    p = subprocess.run([sys.executable, "-c", code], env=ws.env(), capture_output=True, text=True, timeout=600)
    intact = json.loads(jpath.read_text()) == {"a": 1}
    out.append(
        Outcome(
            "full disk: JSON side file",
            p.returncode != 0 and intact,
            f"write_json_atomic under a 64 B limit: exit {p.returncode}, previous file "
            f"{'intact' if intact else 'DAMAGED'}",
        )
    )
    return out


def damaged_files(ws: Workspace, rng: random.Random) -> GroupResult:
    t0 = time.perf_counter()
    outcomes = []
    for fn in (dataset_cases, checkpoint_cases, side_file_cases, calibration_cases, artifact_cases, full_disk_cases):
        outcomes += fn(ws, rng)
    kinds = {k: sum(k in o.detail for o in outcomes) for k in ("refused", "repaired", "harmless", "SILENT")}
    return GroupResult(
        "files",
        "damaged files and a full disk",
        outcomes,
        lost=f"nothing loaded wrong: {kinds['refused']} refused naming the file, {kinds['repaired']} repaired, "
        f"{kinds['harmless']} harmless, {kinds['SILENT']} silent",
        checked="dataset, checkpoint, normalizer.json, config.json, calibration.json, policy.rgbs; "
        "checkpoint save, dataset append, export and JSON writes under a file size limit",
        seconds=time.perf_counter() - t0,
    )
