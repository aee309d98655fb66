"""The tracker step's time against ``TrackerConfig.window_batch``, and whether a tracked
sequence is the same bit for bit with each batch size.

Times one compiled step (every slot alive) on synthetic uk1 frame 0 with its
default-OES detections, for each tracks x particles cell and batch size, in one
process, ``--rounds`` times (``evaluate.timing.tracker_times``, median of
``--repeats`` warm runs). With ``--sequence-frames N`` it also tracks N uk1 frames
(seed 5) at Table 5's slots (16 x 100) with each batch size and says whether every
TrackFrame leaf equals that of all windows at once.

    .venv/bin/python scripts/window_batch_sweep.py --cells 16x100 32x100 100x100 \
        --batches 0 1024 2048 --rounds 3 [--sequence-frames 30]

0 in ``--batches`` is None: every window at once.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", nargs="+", default=["16x100", "32x100", "100x100"],
                    help="TRACKSxPARTICLES")
    ap.add_argument("--batches", type=int, nargs="+", default=[0, 1024])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--sequence-frames", type=int, default=0)
    args = ap.parse_args(argv)

    import jax
    import numpy as np

    from broccoli_jax.detect import default_model
    from broccoli_jax.evaluate.timing import tracker_times
    from broccoli_jax.synth import iter_sequence
    from broccoli_jax.track import TrackerConfig, detect_and_observe, run_sequence, stack_frames, tracker_init

    model, cfg = default_model("oes")
    cloud = next(iter_sequence(jax.random.key(0), "uk1", frames=1))
    obs, meas = jax.device_get(detect_and_observe(cloud.xyz, model, cfg))
    cells = [tuple(int(v) for v in c.split("x")) for c in args.cells]
    for r in range(args.rounds):
        for t, p in cells:
            ms = {b: tracker_times(obs, meas, loop=False, repeats=args.repeats,
                                   config=TrackerConfig(capacity=t, particles=p,
                                                        window_batch=b or None))["step"]
                  for b in args.batches}
            print(f"round {r + 1} {t} x {p}: " + ", ".join(
                f"{b or 'all'} {v:.1f} ms" for b, v in ms.items()), flush=True)

    if args.sequence_frames:
        import table_5

        frames = list(iter_sequence(jax.random.key(5), "uk1", frames=args.sequence_frames))
        pairs = [jax.device_get(detect_and_observe(f.xyz, model, cfg)) for f in frames]
        o = stack_frames([q[0] for q in pairs], device=False)
        m = stack_frames([q[1] for q in pairs], device=False)
        out = {}
        for b in [0] + [b for b in args.batches if b]:
            c = table_5.tracker_config("uk1", window_batch=b or None)
            out[b] = jax.device_get(jax.jit(
                lambda k, c=c: run_sequence(k, tracker_init(c), o, m, config=c)[1])(jax.random.key(0)))
        for b in out:
            if b:
                same = jax.tree.leaves(jax.tree.map(
                    lambda x, y: np.array_equal(x, y, equal_nan=True), out[0], out[b]))
                print(f"{args.sequence_frames} frames at {table_5.CAPACITY} x 100, batches of {b}: "
                      f"{'the same bit for bit' if all(same) else 'different'} as all at once")
    return 0


if __name__ == "__main__":
    sys.exit(main())
