"""How far the clusterings alone could go: for each cached CandidateSet (written by
``make experiments`` to results/cache), the share of counted ground-truth heads that
some candidate overlaps by IoU >= 0.5 (the recall a perfect classifier would reach),
the candidates per frame, and the share of candidates that are heads.

    .venv/bin/python scripts/segmentation_ceiling.py [results/cache]
"""

from __future__ import annotations

import sys
from pathlib import Path

from broccoli_jax.evaluate import CandidateSet


def main() -> None:
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "results/cache")
    paths = sorted(folder.glob("*.npz"))
    if not paths:
        raise SystemExit(f"{folder}: no cached candidate sets (run `make experiments` first)")
    print("set                          reachable recall  candidates/frame  heads among them")
    for path in paths:
        c = CandidateSet.load(path)
        keep = c.valid & ~c.ignored
        reach = (c.iou >= 0.5).any(1).sum() / max(int(c.n_gt.sum()), 1)
        pos = ((c.iou.max(-1) >= 0.5) & keep).sum() / max(int(keep.sum()), 1)
        print(f"{path.stem[:28]:28s} {reach:16.3f}  {keep.sum() / len(c.n_gt):16.1f}  {pos:16.3f}")


if __name__ == "__main__":
    main()
