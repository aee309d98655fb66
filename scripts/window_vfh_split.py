"""Diagnostic: the windows' VFH of one tracker step (8 tracks x 100 particles, 12 x 12
samples each) compiled together with the windows' gather, against the same two parts
compiled as two programs. Medians of warm runs, the two alternating in one sitting.

    .venv/bin/python scripts/window_vfh_split.py [--tracks 8] [--rounds 4]
"""

from __future__ import annotations

import argparse
import importlib

import jax


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracks", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=4)
    args = ap.parse_args(argv)

    from broccoli_jax.detect import default_model
    from broccoli_jax.evaluate.timing import median_ms, populated_tracks
    from broccoli_jax.synth import iter_sequence
    from broccoli_jax.track import TrackerConfig, detect_and_observe, likelihood

    vfh = importlib.import_module("broccoli_jax.describe.vfh")  # the module, not the function
    model, cfg = default_model("oes")
    cloud = next(iter_sequence(jax.random.key(0), "uk1", frames=1, progress=False))
    obs, _ = jax.device_get(detect_and_observe(cloud.xyz, model, cfg))
    tc = TrackerConfig(capacity=args.tracks, particles=100)
    boxes = populated_tracks(jax.random.key(0), obs, config=tc).particles[..., :4]

    def window(o, b):
        return likelihood._window(o.xyz, o.normals, b, tc.samples)

    gather = jax.jit(window)
    hist = jax.jit(lambda p, n, ok: vfh.vfh_points(p, n, ok))
    together = jax.jit(lambda o, b: vfh.vfh_points(*window(o, b)))

    def apart(o, b):
        return hist(*gather(o, b))

    same = bool((apart(obs, boxes) == together(obs, boxes)).all())
    print(f"{args.tracks} tracks x 100 particles, {tc.samples}^2 samples; outputs equal: {same}")
    for _ in range(args.rounds):
        print(f"two programs {median_ms(apart, obs, boxes, repeats=9):.1f} ms, "
              f"one program {median_ms(together, obs, boxes, repeats=9):.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
