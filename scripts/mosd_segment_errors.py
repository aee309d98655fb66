"""Why a clustering misses mOSD objects: for each test object (>= 200 points), the
segment holding most of its points either matches it (IoU >= 0.5), holds under half of
it (the object is split), or holds most of it and more besides (merged with its
neighbours or what it stands on), or there is none (its points are in no segment).

    .venv/bin/python scripts/mosd_segment_errors.py [--data ../shared/data/mosd]
        [--methods fec oes] [--support-plane 0.01] [--test N]

Uses experiments/mosd.py's detector settings (PCL's clustering distances, sphere filter
1.2 m); prints one line per method.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))


def classify(seg: np.ndarray, inst: np.ndarray, *, min_points: int = 200) -> dict:
    """Counts of matched / split / merged / unsegmented objects of one frame: ``seg``
    i32[H, W] segments (0 = none), ``inst`` i32[H, W] object ids (0 = none)."""
    out = dict.fromkeys(("matched", "split", "merged", "unsegmented"), 0)
    for k in np.unique(inst[inst > 0]):
        m = inst == k
        if m.sum() < min_points:
            continue
        ids, cnt = np.unique(seg[m], return_counts=True)
        best = ids[np.argmax(cnt)]
        if best == 0:
            out["unsegmented"] += 1
            continue
        s = seg == best
        inter = (s & m).sum()
        if inter / (s | m).sum() >= 0.5:
            out["matched"] += 1
        elif inter / m.sum() < 0.5:
            out["split"] += 1
        else:
            out["merged"] += 1
    return out


def main(argv=None) -> int:
    import jax
    import jax.numpy as jnp
    import mosd

    from broccoli_jax.detect.pipeline import candidates
    from broccoli_jax.io import iter_frames
    from broccoli_jax.segment.overlap import MOSD, instance_map

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=mosd.DATA)
    ap.add_argument("--methods", nargs="+", default=["fec", "oes"])
    ap.add_argument("--support-plane", type=float, default=None)
    ap.add_argument("--test", type=int, default=None, help="the first N test frames only")
    args = ap.parse_args(argv)
    frames = [c for _, c in iter_frames(args.data / "test")][:args.test]
    for method in args.methods:
        config = mosd.mosd_config(method, support_plane=args.support_plane)
        seg_of = jax.jit(lambda x, config=config: candidates(x, config=config).segments.label)
        total = dict.fromkeys(("matched", "split", "merged", "unsegmented"), 0)
        for c in frames:
            inst = np.asarray(instance_map(c.label, scheme=MOSD)[0])
            for k, v in classify(np.asarray(seg_of(jnp.asarray(c.xyz))), inst).items():
                total[k] += v
        print(f"{method}: {len(frames)} frames, " + ", ".join(f"{k} {v}" for k, v in total.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
