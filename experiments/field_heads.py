"""How much each preset gives the CNN to learn from in ``experiments.table_4``: the
distinct heads of the field, those in the frames the CNN is fitted on (the chapter-3
75 % less its 25 % validation split), and the class weights of those frames.

    python -m experiments.field_heads [--frames 300] [--presets uk1 uk2 spain]

Heads are counted by their ground-truth id (every head, immature ones included, that
shows at least one point in a frame).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from experiments import protocol


def heads(frames) -> set[int]:
    """The distinct nonzero ground-truth labels of ``frames``."""
    ids = set()
    for f in frames:
        ids.update(int(v) for v in np.unique(np.asarray(f.label)) if v > 0)
    return ids


def main(argv=None) -> int:
    from broccoli_jax.cnn.train import class_weights, prepare, split_indices

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--presets", nargs="+", default=["uk1", "uk2", "spain"])
    args = ap.parse_args(argv)
    print("preset  frames  heads in field  fit frames  heads in them  class weights (bg, head)")
    for p in args.presets:
        frames = protocol.render(p, args.frames, progress=False)
        tr, _ = protocol.split(len(frames))
        fit, _, _ = split_indices(len(tr), seed=protocol.SPLIT_SEED, test=0.0)
        fitted = [frames[tr[i]] for i in fit]
        w = class_weights(prepare(fitted))
        print(f"{p:<6}  {len(frames):>6}  {len(heads(frames)):>14}  {len(fitted):>10}  "
              f"{len(heads(fitted)):>13}  {w[0]:.3f}, {w[1]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
