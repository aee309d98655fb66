"""The ``broccoli-jax`` command: synth, show, demo, bench."""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main"]


def _table(rows: list[dict], *, title: str | None = None) -> str:
    """A plain-text table (right-aligned numbers) of a list of same-keyed dicts."""
    if not rows:
        return ""
    keys = list(rows[0])
    cells = [[k for k in keys]] + [[_fmt(r[k]) for k in keys] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(keys))]
    lines = []
    if title:
        lines.append(title)
    for n, row in enumerate(cells):
        lines.append("  ".join(
            c.ljust(w) if n == 0 or not isinstance(rows[n - 1][k], (int, float)) else c.rjust(w)
            for c, w, k in zip(row, widths, keys, strict=True)))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def _machine() -> str:
    import os

    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _frame_stats(cloud) -> dict:
    z = np.asarray(cloud.xyz)[..., 2]
    label = np.asarray(cloud.label)
    return {"valid %": 100.0 * float(np.isfinite(z).mean()),
            "mean depth m": float(np.nanmean(z)) if np.isfinite(z).any() else float("nan"),
            "heads": int(len(np.unique(label[label > 0]))),
            "head px": int((label > 0).sum())}


def cmd_synth(args) -> int:
    from broccoli_jax.synth import get_preset, write_sequence

    preset = get_preset(args.preset)
    t0 = time.perf_counter()
    out = write_sequence(args.out, args.seed, preset, frames=args.frames, data=args.data,
                         overwrite=args.overwrite, progress=not args.quiet)
    dt = time.perf_counter() - t0
    meta = json.loads((out / "scene.json").read_text())
    print(f"wrote {meta['frames']} frames of {preset.name} ({len(meta['heads'])} heads in the "
          f"field) to {out} in {dt:.1f} s")
    return 0


def cmd_show(args) -> int:
    from broccoli_jax.io import read_pcd
    from broccoli_jax.plot import save_frame_png

    cloud = read_pcd(args.frame, require_organized=True)
    out = Path(args.out) if args.out else Path(args.frame).with_suffix(".png")
    if args.stages:
        from broccoli_jax.plot import save_stages_png

        save_stages_png(cloud, out, title=args.title or Path(args.frame).name)
    else:
        save_frame_png(cloud, out, title=args.title or Path(args.frame).name)
    stats = _frame_stats(cloud)
    print(f"{args.frame}: {cloud.shape[1]}x{cloud.shape[0]}, {stats['valid %']:.1f}% valid, "
          f"{len(np.unique(np.asarray(cloud.label)))} distinct labels -> {out}")
    return 0


def cmd_demo(args) -> int:
    """Renders a short field, writes and re-reads it, summarises it, draws a frame."""
    from broccoli_jax.io import iter_frames
    from broccoli_jax.plot import save_frame_png
    from broccoli_jax.synth import get_preset, write_sequence

    out = Path(args.out)
    preset = get_preset(args.preset)
    print(f"broccoli-jax demo: {args.frames} frames of the synthetic '{preset.name}' field "
          f"({preset.variety}, {preset.fps} fps, {preset.overlap:.0%} overlap), seed {args.seed}")
    t0 = time.perf_counter()
    seq = write_sequence(out / "frames", args.seed, preset, frames=args.frames, overwrite=True,
                         progress=not args.quiet)
    t_render = time.perf_counter() - t0
    rows, clouds = [], []
    t0 = time.perf_counter()
    for path, cloud in iter_frames(seq):
        clouds.append(cloud)
        rows.append({"frame": path.stem, **_frame_stats(cloud)})
    t_read = time.perf_counter() - t0
    t_kernels = _demo_kernels(clouds, rows)
    print()
    step = max(1, len(rows) // 8)
    print(_table(rows[::step], title=f"one frame in {step}, read back from {seq}"))
    meta = json.loads((seq / "scene.json").read_text())
    seen = sorted({int(i) for c in clouds for i in np.unique(np.asarray(c.label)) if i > 0})
    print()
    print(_table([
        {"stage": "synth + write PCD", "total s": t_render, "per frame ms":
         1e3 * t_render / len(rows)},
        {"stage": "read PCD", "total s": t_read, "per frame ms": 1e3 * t_read / len(rows)},
        {"stage": "filter+normals+edges+OES+VFH", "total s": t_kernels,
         "per frame ms": 1e3 * t_kernels / len(rows)},
    ], title="stages (the first frame includes JIT compilation)"))
    print(f"\n{len(seen)} distinct heads seen (ids {seen[:12]}{' ...' if len(seen) > 12 else ''}) "
          f"of {len(meta['heads'])} in the field")
    best = int(np.argmax([r["head px"] for r in rows]))
    png = save_frame_png(clouds[best], out / "frame.png",
                         title=f"synthetic {preset.name}, {rows[best]['frame']}")
    print(f"picture of the frame with most head pixels: {png}")
    from broccoli_jax.plot import save_stages_png

    png = save_stages_png(clouds[best], out / "stages.png",
                          title=f"chapter-3 stages, synthetic {preset.name}, {rows[best]['frame']}")
    print(f"its normals, curvature, edges and four clusterings: {png}")
    return 0


def _demo_kernels(clouds, rows) -> float:
    """Runs the chapter-3 chain on every frame; adds OES segment counts to ``rows``.

    A segment "covers a head" when at least half of its points are labelled head.
    """
    import jax

    from broccoli_jax.describe import vfh
    from broccoli_jax.geometry import normals, sphere_filter
    from broccoli_jax.segment import ClusterConfig, cluster

    cfg = ClusterConfig(method="oes", capacity=64)

    @jax.jit
    def chain(xyz):
        xyz = sphere_filter(xyz, 1.5)
        surf = normals(xyz)
        seg = cluster(xyz, surf.normals, surf.curvature, config=cfg)
        return seg.label, seg.valid, vfh(xyz, surf.normals, seg.label, capacity=cfg.capacity)

    t0 = time.perf_counter()
    for cloud, row in zip(clouds, rows, strict=True):
        label, valid, _ = jax.block_until_ready(chain(cloud.xyz))
        label = np.asarray(label)
        head = np.asarray(cloud.label) > 0
        n_seg = int(np.asarray(valid).sum())
        covering = sum(1 for k in range(1, n_seg + 1)
                       if head[label == k].mean() >= 0.5) if n_seg else 0
        row["OES segments"] = n_seg
        row["covering a head"] = covering
    return time.perf_counter() - t0


def _bench_render(args) -> list[dict]:
    from broccoli_jax.synth import get_preset, iter_sequence, make_field

    rows = []
    for name in args.presets:
        preset = get_preset(name)
        list(iter_sequence(args.seed + 1, preset, frames=3))  # warm up (JIT compile)
        times = []
        for r in range(args.render_repeats):
            t0 = time.perf_counter()
            field = make_field(args.seed + r, preset, frames=args.render_frames)
            for _ in iter_sequence(args.seed + r, preset, field=field, progress=not args.quiet):
                pass
            times.append(time.perf_counter() - t0)
        rows.append({"preset": name, "frames": args.render_frames,
                     "render median s": statistics.median(times),
                     "per frame ms": 1e3 * statistics.median(times) / args.render_frames,
                     "repeats": args.render_repeats})
    return rows


def _bench_io(args) -> list[dict]:
    import tempfile

    from broccoli_jax.io import read_pcd, write_pcd
    from broccoli_jax.synth import get_preset, iter_sequence

    cloud = next(iter_sequence(args.seed, get_preset("uk1"), frames=1))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for data in ("binary_compressed", "binary", "ascii"):
            path = Path(tmp) / f"f_{data}.pcd"
            tw, tr = [], []
            for _ in range(5):
                t0 = time.perf_counter()
                write_pcd(path, cloud, data=data)
                tw.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                read_pcd(path)
                tr.append(time.perf_counter() - t0)
            rows.append({"DATA": data, "write ms": 1e3 * statistics.median(tw),
                         "read ms": 1e3 * statistics.median(tr),
                         "file MB": path.stat().st_size / 1e6})
    return rows


def _bench_frames(args) -> list[tuple[str, object]]:
    """(name, xyz) of the frames to time: the given files, else a synthetic 512x424
    frame and the real 640x480 mOSD frame shipped with the tests."""
    from broccoli_jax.io import read_pcd
    from broccoli_jax.synth import get_preset, iter_sequence

    if args.frames:
        return [(Path(f).name, read_pcd(f).xyz) for f in args.frames]
    out = [("synthetic uk1 512x424", next(iter_sequence(args.seed, get_preset("uk1"),
                                                         frames=1)).xyz)]
    real = Path(__file__).resolve().parents[1] / "tests" / "data" / "mosd" / "test30.pcd"
    if real.is_file():
        out.append(("mOSD test30 640x480", read_pcd(real).xyz))
    return out


def cmd_bench(args) -> int:
    """Medians of warm, compiled runs of every stage; optional rendering and PCD I/O."""
    import jax
    import jax.numpy as jnp

    from broccoli_jax.evaluate.timing import kernel_stages, median_ms, stage_times

    when = f"{_machine()}, {time.strftime('%Y-%m-%d')}"
    report: dict = {}
    rows = []
    for name, xyz in _bench_frames(args):
        times = stage_times(xyz, repeats=args.repeats)
        h, w = np.asarray(xyz).shape[:2]
        batch = jnp.stack([jnp.asarray(xyz)] * args.batch)
        chain = jax.jit(jax.vmap(kernel_stages()["chain"]))
        ms = median_ms(chain, batch, repeats=max(3, args.repeats // 2))
        times["chain_vmap_fps"] = 1e3 * args.batch / ms
        report[f"{w}x{h}"] = report.get(f"{w}x{h}", {}) | {k: round(v, 3) for k, v in
                                                           times.items()}
        rows.append({"frame": name, **{k: v for k, v in times.items()}})
    stages = [k for k in rows[0] if k != "frame"]
    print(f"chapter-3 stages, median ms of {args.repeats} warm compiled runs ({when}); "
          f"chain = filter+normals+edges+OES+VFH, chain_vmap_fps = frames/s of "
          f"vmap(chain) over {args.batch} frames")
    print(_table([{"stage": k, **{r["frame"]: r[k] for r in rows}} for k in stages]))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    if args.render:
        print()
        print(_table(_bench_render(args), title=f"synthetic field rendering ({when})"))
    if args.io:
        print()
        print(_table(_bench_io(args), title="PCD I/O, one 512x424 frame, median of 5"))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="broccoli-jax", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render a synthetic field sequence to a folder of PCDs")
    s.add_argument("--preset", default="uk1", help="uk1, uk2 or spain (default uk1)")
    s.add_argument("--frames", type=int, default=None, help="frames (default: the preset's 300)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--data", default="binary_compressed",
                   choices=("ascii", "binary", "binary_compressed"))
    s.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("show", help="draw depth, colour and labels of a PCD frame as a PNG")
    s.add_argument("frame", help="an organised .pcd file")
    s.add_argument("--out", default=None, help="PNG path (default: beside the frame)")
    s.add_argument("--title", default=None)
    s.add_argument("--stages", action="store_true",
                   help="draw normals, curvature, edges and the four clusterings instead")
    s.set_defaults(func=cmd_show)

    s = sub.add_parser("demo", help="the quick-start demo on the embedded synthetic data")
    s.add_argument("--out", default="results/demo")
    s.add_argument("--preset", default="uk1")
    s.add_argument("--frames", type=int, default=24)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("bench", help="time the stages (medians of warm, compiled runs)")
    s.add_argument("frames", nargs="*", help="organised PCD files (default: a synthetic "
                   "512x424 frame and the real mOSD frame in tests/data)")
    s.add_argument("--json", default=None, help="write {frame size: {stage: ms}} here")
    s.add_argument("--repeats", type=int, default=7)
    s.add_argument("--batch", type=int, default=4, help="frames per vmap batch")
    s.add_argument("--render", action="store_true", help="also time whole synthetic presets")
    s.add_argument("--presets", nargs="+", default=["uk1", "uk2", "spain"])
    s.add_argument("--render-frames", type=int, default=300)
    s.add_argument("--render-repeats", type=int, default=3)
    s.add_argument("--io", action="store_true", help="also time PCD writing and reading")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from broccoli_jax.io import DepthError, PCDError

    try:
        return args.func(args)
    except (PCDError, DepthError, FileNotFoundError, FileExistsError, NotADirectoryError,
            ValueError) as err:
        print(f"broccoli-jax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
