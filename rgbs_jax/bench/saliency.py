"""Saliency rendering throughput and latency: ``python -m rgbs_jax.bench.saliency [--quick]``.

Measures the whole per-step saliency path used in simulation: world-frame contacts of W worlds
-> projection into C = 2 cameras -> one (H, W) map per world and camera
(:func:`rgbs_jax.saliency.render_saliency_views` vmapped over worlds), for the chunked separable
renderer at several ``contacts_per_step`` and for the dense ``O(H W M)`` reference
(:func:`render_saliency_dense`, the baseline), measured in the same run on the same device.
Reports the median wall time per call (after a warm-up call that compiles; ``block_until_ready``)
and maps/s (= worlds x cameras / time); the ratio column is the speed-up over the dense baseline
at the same batch (or, where the baseline was skipped for memory, over its best throughput for
that contact count and resolution, marked ``*``).

Extend it by adding a function ``(config) -> list[Row]`` to :data:`BENCHMARKS`; rows share the
table. ``tactile`` adds the tactile simulation's cost per env step (``rgbs_jax.bench.tactile``,
against its NumPy implementation).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import statistics
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax.saliency import (
    RENDERERS,
    CameraParams,
    intrinsics_from_fovy,
    project_points,
    render_saliency_dense,
    render_saliency_views,
)


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """What to measure. ``quick()`` is sized for a 2-core CPU, the defaults for one GPU."""

    worlds: tuple[int, ...] = (1, 64, 1024)
    contacts: tuple[int, ...] = (44, 256, 512)  # 44 = the real hand's tactile nodes
    resolutions: tuple[int, ...] = (96, 224)
    contacts_per_step: tuple[int, ...] = (1, 16, 64, 256)
    # renderers of `render_saliency` (`rgbs_jax.saliency.gaussian.RENDERERS`): "fold" at each
    # contacts_per_step, "reduce" and "pallas" once each ("pallas" off a GPU runs in Pallas'
    # interpreter: correct, far too slow to time, so it is dropped there)
    renderers: tuple[str, ...] = RENDERERS
    cameras: int = 2
    repeats: int = 10
    # The dense baseline is skipped where its (worlds, cameras, M, H, W) float32 array would
    # exceed this many bytes (XLA may fuse it away, but we do not rely on that).
    dense_max_bytes: float = 8e9
    seed: int = 0

    def __post_init__(self):
        bad = [r for r in self.renderers if r not in RENDERERS]
        if not self.renderers or bad:
            raise ValueError(f"renderers must be a non-empty subset of {RENDERERS}, got {self.renderers!r}")
        for name in ("worlds", "contacts", "resolutions", "contacts_per_step"):
            values = getattr(self, name)
            if not values or any((not isinstance(v, int)) or v <= 0 for v in values):
                raise ValueError(f"{name} must be a non-empty tuple of positive ints, got {values!r}")
        if self.cameras <= 0 or self.repeats <= 0:
            raise ValueError(f"cameras and repeats must be > 0, got {self.cameras=} {self.repeats=}")

    @classmethod
    def quick(cls) -> BenchConfig:
        return cls(
            worlds=(1, 8),
            contacts=(44, 256),
            resolutions=(96, 224),
            contacts_per_step=(16,),
            renderers=("fold", "reduce"),
            repeats=3,
            dense_max_bytes=2e9,
        )


@dataclasses.dataclass
class Row:
    """One measured configuration."""

    bench: str
    impl: str
    worlds: int
    cameras: int
    contacts: int
    resolution: int
    ms_per_call: float | None  # median wall time of one call (all worlds and cameras), ms
    maps_per_s: float | None
    speedup: float | None = None  # vs the dense baseline
    speedup_note: str = ""
    note: str = ""


def time_fn(fn: Callable, *args, repeats: int) -> float:
    """Median seconds per call of a jitted ``fn(*args)`` after one warm-up (compile) call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _scene(rng: np.random.Generator, worlds: int, contacts: int, resolution: int, cameras: int):
    """Contacts in a 0.3 m cube seen by ``cameras`` cameras 1 m away (most project inside)."""
    K = intrinsics_from_fovy(45.0, resolution, resolution)
    angles = np.linspace(0.0, np.pi / 2, cameras)
    Rs, ts = [], []
    for a in angles:  # cameras on a circle around the origin, looking at it
        c, s = np.cos(a), np.sin(a)
        R = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
        Rs.append(R)
        ts.append(np.array([0.0, 0.0, 1.0]))  # origin is 1 m in front
    cams = CameraParams(
        jnp.broadcast_to(K, (cameras, 3, 3)),
        jnp.asarray(np.stack(Rs), jnp.float32),
        jnp.asarray(np.stack(ts), jnp.float32),
    )
    points = jnp.asarray(rng.uniform(-0.15, 0.15, size=(worlds, contacts, 3)), jnp.float32)
    force = rng.exponential(1.0, size=(worlds, contacts)).astype(np.float32)
    force[rng.uniform(size=force.shape) < 0.2] = 0.0
    return points, jnp.asarray(force), cams


def _views_dense(points, force, cameras, *, height, width):
    K, R, t = cameras
    uv, _, valid = project_points(points, K, R, t, height=height, width=width)
    return render_saliency_dense(uv, valid, force, height=height, width=width)


def _is_oom(err: Exception) -> bool:
    text = str(err)
    return "RESOURCE_EXHAUSTED" in text or "Out of memory" in text or "out of memory" in text


def bench_saliency_views(config: BenchConfig) -> list[Row]:
    """Project + render for (worlds, 2 cameras), chunked renderer vs the dense baseline."""
    rng = np.random.default_rng(config.seed)
    renderers = [r for r in config.renderers if r != "pallas" or jax.default_backend() == "gpu"]
    rows: list[Row] = []
    for res in config.resolutions:
        for m in config.contacts:
            best_dense = None
            group: list[Row] = []
            for w in config.worlds:
                points, force, cams = _scene(rng, w, m, res, config.cameras)
                n_maps = w * config.cameras
                impls: list[tuple[str, Callable]] = []
                dense_bytes = 4.0 * n_maps * m * res * res
                if dense_bytes <= config.dense_max_bytes:
                    impls.append(("dense (baseline)", _views_dense))
                else:
                    group.append(
                        Row(
                            "saliency_views",
                            "dense (baseline)",
                            w,
                            config.cameras,
                            m,
                            res,
                            None,
                            None,
                            note=f"skipped: {dense_bytes / 1e9:.0f} GB dense array",
                        )
                    )
                for renderer in renderers:
                    if renderer == "fold":
                        impls += [
                            (
                                f"chunked cps={cps}",
                                functools.partial(render_saliency_views, contacts_per_step=cps, renderer="fold"),
                            )
                            for cps in config.contacts_per_step
                        ]
                    else:
                        impls.append((renderer, functools.partial(render_saliency_views, renderer=renderer)))
                reference = None
                for name, views in impls:
                    fn = jax.jit(jax.vmap(functools.partial(views, cameras=cams, height=res, width=res)))
                    try:
                        sec = time_fn(fn, points, force, repeats=config.repeats)
                    except Exception as err:  # noqa: BLE001 - OOM, or a Pallas kernel that failed to
                        # compile, is a row of the table; anything else in the XLA renderers is a bug
                        if not (_is_oom(err) or name == "pallas"):
                            raise
                        first = (str(err).strip().splitlines() or [type(err).__name__])[0][:160]
                        group.append(
                            Row(
                                "saliency_views",
                                name,
                                w,
                                config.cameras,
                                m,
                                res,
                                None,
                                None,
                                note="OOM" if _is_oom(err) else f"failed: {type(err).__name__}: {first}",
                            )
                        )
                        print(
                            f"  {name}: {w} worlds x {config.cameras} cams, {m} contacts, {res}^2: {group[-1].note}",
                            flush=True,
                        )
                        continue
                    # every implementation's maps against the first one's (the dense baseline where run)
                    maps = fn(points, force)  # compared on the device: no map leaves it
                    note = ""
                    if reference is None:
                        reference = (name, maps)
                    else:
                        err = float(jnp.max(jnp.abs(maps - reference[1])))
                        note = f"max diff vs {reference[0].split(' ')[0]} {err:.1e}"
                    row = Row("saliency_views", name, w, config.cameras, m, res, 1e3 * sec, n_maps / sec, note=note)
                    group.append(row)
                    # progress: a run stopped by a time limit still shows what it measured
                    print(
                        f"  {name}: {w} worlds x {config.cameras} cams, {m} contacts, {res}^2: "
                        f"{1e3 * sec:.3f} ms, {n_maps / sec:,.0f} maps/s",
                        flush=True,
                    )
                    if name.startswith("dense"):
                        best_dense = max(best_dense or 0.0, row.maps_per_s)
            # Speed-ups against the baseline at the same batch, else its best throughput (marked *).
            dense_at = {r.worlds: r.maps_per_s for r in group if r.impl.startswith("dense") and r.maps_per_s}
            for r in group:
                if r.maps_per_s is None or r.impl.startswith("dense"):
                    continue
                if r.worlds in dense_at:
                    r.speedup = r.maps_per_s / dense_at[r.worlds]
                elif best_dense:
                    r.speedup, r.speedup_note = r.maps_per_s / best_dense, "*"
            rows.extend(group)
    return rows


# Everything this module measures; add entries (name -> function of the config) to extend it.
def bench_tactile(config: BenchConfig) -> list[Row]:
    """The tactile simulation's cost per env step (dense contacts + 44 readings) on the robot's
    ~500 hand points, vmapped over worlds; baseline: the same model in NumPy (one world at a time).
    The ``maps / s`` column holds tactile world-steps per second, ``contacts`` the sample points."""
    from rgbs_jax.bench import tactile as tactile_bench  # pylint: disable=import-outside-toplevel

    rows = []
    for r in tactile_bench.run(worlds=config.worlds, max_points=(512,), repeats=max(1, config.repeats // 2)):
        rows.append(
            Row(
                bench="tactile_step",
                impl="jax",
                worlds=r["worlds"],
                cameras=0,
                contacts=r["points"],
                resolution=0,
                ms_per_call=r["jax_ms"],
                maps_per_s=r["worlds"] / (r["jax_ms"] * 1e-3),
                speedup=r["ratio"],
                speedup_note=" (vs NumPy)",
                note=f"max |jax - numpy| {r['max_abs_diff']:.1e} N",
            )
        )
    return rows


BENCHMARKS: dict[str, Callable[[BenchConfig], list[Row]]] = {
    "saliency_views": bench_saliency_views,
    "tactile": bench_tactile,
}


def format_markdown(rows: list[Row], header: str = "") -> str:
    lines = [header] if header else []
    lines += [
        "| bench | impl | worlds x cams | contacts | res | ms / call | maps / s | x dense | note |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ms = f"{r.ms_per_call:.3f}" if r.ms_per_call is not None else "-"
        mps = f"{r.maps_per_s:,.0f}" if r.maps_per_s is not None else "-"
        sp = f"{r.speedup:.1f}{r.speedup_note}" if r.speedup is not None else "-"
        lines.append(
            f"| {r.bench} | {r.impl} | {r.worlds} x {r.cameras} | {r.contacts} | "
            f"{r.resolution}^2 | {ms} | {mps} | {sp} | {r.note} |"
        )
    return "\n".join(lines)


def device_description() -> str:
    d = jax.devices()[0]
    return f"{d.platform}: {getattr(d, 'device_kind', '')} (jax {jax.__version__})"


def run(config: BenchConfig, only: tuple[str, ...] = ()) -> list[Row]:
    rows = []
    for name, bench in BENCHMARKS.items():
        if only and name not in only:
            continue
        rows.extend(bench(config))
    return rows


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",") if v)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="small sizes for a CPU")
    p.add_argument("--worlds", type=_ints, help="comma-separated, e.g. 1,64,1024")
    p.add_argument("--contacts", type=_ints, help="comma-separated, e.g. 44,256,512")
    p.add_argument("--resolutions", type=_ints, help="comma-separated, e.g. 96,224")
    p.add_argument("--contacts-per-step", type=_ints, help="comma-separated, e.g. 1,16,64")
    p.add_argument(
        "--renderers",
        type=lambda t: tuple(v for v in t.split(",") if v),
        help=f"comma-separated subset of {list(RENDERERS)}",
    )
    p.add_argument("--repeats", type=int)
    p.add_argument(
        "--dense-max-gb", type=float, help="skip the dense baseline above this array size (default 8; 0 skips it)"
    )
    p.add_argument("--only", default="", help=f"comma-separated subset of {list(BENCHMARKS)}")
    p.add_argument("--out", help="write the table to FILE (.json: rows as JSON; else markdown)")
    args = p.parse_args(argv)
    config = BenchConfig.quick() if args.quick else BenchConfig()
    overrides = {
        k: v
        for k, v in (
            ("worlds", args.worlds),
            ("contacts", args.contacts),
            ("resolutions", args.resolutions),
            ("contacts_per_step", args.contacts_per_step),
            ("renderers", args.renderers),
            ("repeats", args.repeats),
            ("dense_max_bytes", None if args.dense_max_gb is None else args.dense_max_gb * 1e9),
        )
        if v is not None
    }
    try:
        config = dataclasses.replace(config, **overrides)
    except ValueError as err:
        raise SystemExit(f"bench.saliency: {err}") from None
    only = tuple(v for v in args.only.split(",") if v)
    unknown = [v for v in only if v not in BENCHMARKS]
    if unknown:
        raise SystemExit(f"--only: unknown benchmark(s) {unknown}; known: {list(BENCHMARKS)}")
    rows = run(config, only)
    header = f"Saliency benchmark on {device_description()}, median of {config.repeats} calls"
    table = format_markdown(rows, header)
    print(table)
    if args.out:
        with open(args.out, "w") as f:
            if args.out.endswith(".json"):
                json.dump(
                    {
                        "device": device_description(),
                        "config": dataclasses.asdict(config),
                        "rows": [dataclasses.asdict(r) for r in rows],
                    },
                    f,
                    indent=1,
                )
            else:
                f.write(table + "\n")


if __name__ == "__main__":
    main()
