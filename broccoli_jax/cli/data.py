"""``broccoli-jax synth`` and ``show``: synthetic fields to PCD folders, and pictures of a frame."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from broccoli_jax.cli._format import nonneg_int, nonnegative, positive_int


def _frame_stats(cloud) -> dict:
    z = np.asarray(cloud.xyz)[..., 2]
    label = np.asarray(cloud.label)
    return {"valid %": 100.0 * float(np.isfinite(z).mean()),
            "mean depth m": float(np.nanmean(z)) if np.isfinite(z).any() else float("nan"),
            "heads": int(len(np.unique(label[label > 0]))),
            "head px": int((label > 0).sum())}


def cmd_synth(args) -> int:
    from broccoli_jax.io.outputs import check_output_folder
    from broccoli_jax.synth import get_preset, write_sequence

    preset = get_preset(args.preset)
    check_output_folder(args.out, overwrite=args.overwrite, replace_own=False)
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
    from broccoli_jax.io.bag import is_bag, iter_bag
    from broccoli_jax.io.outputs import check_output_file
    from broccoli_jax.plot import save_frame_png

    if is_bag(args.frame):
        frame = next((f for f in iter_bag(args.frame, args.topic) if f.index >= args.index), None)
        if frame is None:
            raise ValueError(f"{args.frame}: no readable frame at or after message {args.index}")
        cloud, name = frame.cloud, f"{Path(args.frame).name} {frame.name}"
        what = f"{args.frame} {frame.name} (stamp {frame.stamp_ns} ns)"
        default_png = f"{Path(args.frame).stem}_{frame.name}.png"
    else:
        if args.topic is not None:
            raise ValueError(f"--topic {args.topic} names a topic of a ROS bag; {args.frame} "
                             "is a PCD file")
        cloud = read_pcd(args.frame, require_organized=True)
        name, default_png = Path(args.frame).name, Path(args.frame).stem + ".png"
        what = args.frame
    # Default: the current folder, not beside the data (which may be read-only, or a
    # recording the user keeps clean).
    out = Path(args.out) if args.out else Path(default_png)
    if out.suffix.lower() != ".png":
        out = out.with_name(out.name + ".png")
    check_output_file(out, example="frame.png")  # before the drawing
    if args.filter_radius or args.support_plane:
        from broccoli_jax.geometry import remove_support_plane, sphere_filter

        xyz = cloud.xyz
        if args.filter_radius:
            xyz = sphere_filter(xyz, args.filter_radius)
        if args.support_plane:
            xyz, plane = remove_support_plane(xyz, margin=args.support_plane)
            print(f"plane {np.round(np.asarray(plane.normal, np.float64), 3).tolist()} . p + "
                  f"{float(plane.offset):.3f} = 0 holds {100 * float(plane.inliers):.1f}% of "
                  "the points; removed with everything beyond it")
        cloud = cloud.replace(xyz=np.asarray(xyz))
    if args.stages:
        from broccoli_jax.plot import save_stages_png

        print("computing the normals, edges and four clusterings (the first run compiles "
              "them: a minute or two on a CPU)...", file=sys.stderr)
        save_stages_png(cloud, out, title=args.title or name)
    else:
        save_frame_png(cloud, out, title=args.title or name)
    stats = _frame_stats(cloud)
    print(f"{what}: {cloud.shape[1]}x{cloud.shape[0]}, {stats['valid %']:.1f}% valid, "
          f"{len(np.unique(np.asarray(cloud.label)))} distinct labels -> {out}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("synth", help="render a synthetic field sequence to a folder of PCDs")
    s.add_argument("--preset", default="uk1", help="uk1, uk2 or spain (default uk1)")
    s.add_argument("--frames", type=positive_int, default=None, help="frames (default: the preset's 300)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--data", default="binary_compressed",
                   choices=("ascii", "binary", "binary_compressed"))
    s.add_argument("--overwrite", action="store_true", help="replace an earlier synth run in "
                   "--out (only its own files: others there are kept)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_synth)
    s = sub.add_parser("show", help="draw depth, colour and labels of a PCD frame as a PNG")
    s.add_argument("frame", help="an organised .pcd file, or a ROS bag (see --topic, --index)")
    s.add_argument("--topic", default=None, help="a bag's topic of frames (default: its only one)")
    s.add_argument("--index", type=nonneg_int, default=0,
                   help="a bag's frame to draw: its message index in the topic (default 0)")
    s.add_argument("--out", default=None, help="PNG path (default: FRAME.png in the current "
                   "folder; .png is added when missing)")
    s.add_argument("--title", default=None)
    s.add_argument("--stages", action="store_true",
                   help="draw normals, curvature, edges and the four clusterings instead")
    s.add_argument("--filter-radius", type=nonnegative, default=None,
                   help="sphere filter first: drop the points farther than this (metres)")
    s.add_argument("--support-plane", type=nonnegative, default=None, metavar="MARGIN",
                   help="then drop the dominant plane (a table): the points within MARGIN "
                   "metres above it and all beyond it (not in the thesis)")
    s.set_defaults(func=cmd_show)
