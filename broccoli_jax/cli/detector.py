"""``broccoli-jax train``, ``detect`` and ``evaluate``: the chapter-3 detector on
users' own PCD files and folders."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from broccoli_jax.cli._format import _table
from broccoli_jax.io.atomic import atomic_write

__all__ = ["add_commands"]


def _scheme(args):
    from broccoli_jax.segment.overlap import InstanceScheme

    return InstanceScheme(first=args.first_instance_label, divisor=args.instance_divisor)


def _overrides(config, args):
    changes = {}
    if getattr(args, "filter_radius", None) is not None:
        changes["filter_radius"] = None if args.filter_radius <= 0 else args.filter_radius
    if getattr(args, "threshold", None) is not None:
        changes["score_threshold"] = args.threshold
    return config.replace(**changes) if changes else config


def _model_and_config(args):
    from broccoli_jax.classify import load_model
    from broccoli_jax.detect import DetectorConfig, default_model

    if args.model is None:
        model, config = default_model(args.method or "oes")
        source = f"default {model.meta['method']} model"
    else:
        model = load_model(args.model, method=args.method)
        config = DetectorConfig.from_dict(model.meta["detector_config"])
        source = str(args.model)
    return model, _overrides(config, args), source


class _Frames:
    """Readable frames of the inputs; unreadable ones are reported and counted."""

    def __init__(self, inputs):
        from broccoli_jax.io import list_inputs

        self.paths = list_inputs(inputs)
        self.skipped: list[str] = []

    def _skip(self, err) -> None:
        self.skipped.append(str(err))
        print(f"skipping {err}", file=sys.stderr)

    def __iter__(self):
        from broccoli_jax.io import iter_inputs

        yield from iter_inputs(self.paths, on_error=self._skip)

    def clouds(self):
        for _, cloud in self:
            yield cloud

    def summary(self) -> str:
        return (f"{len(self.paths) - len(self.skipped)} frames read, "
                f"{len(self.skipped)} unreadable and skipped")


def cmd_train(args) -> int:
    from broccoli_jax.classify import save_model
    from broccoli_jax.detect import DetectorConfig, train_detector

    config = _overrides(DetectorConfig().with_method(args.method or "oes"), args)
    frames = _Frames(args.inputs)
    t0 = time.perf_counter()
    model = train_detector(frames.clouds(), config=config, scheme=_scheme(args),
                           grid_search=args.grid_search, C=args.C, gamma=args.gamma,
                           positive_iou=args.positive_iou, progress=not args.quiet,
                           source=" ".join(str(p) for p in args.inputs))
    path = save_model(args.out, model)
    m = model.meta
    print(f"trained a {config.method} model on {m['n_train']} segments ({m['n_positive']} "
          f"broccoli) from {frames.summary()}: {m['n_support']} support vectors, C = "
          f"{m['C']:.4g}, gamma = {m['gamma']:.4g}, in {time.perf_counter() - t0:.1f} s")
    print(f"model written to {path}")
    return 0


def detection_rows(frame: str, det) -> tuple[list[dict], np.ndarray]:
    """JSON rows and the i32[H, W] label map (0 nothing, k detection k) of one frame."""
    pos = np.flatnonzero(np.asarray(det.positive))
    seg = np.asarray(det.segments)
    lut = np.zeros(len(np.asarray(det.valid)) + 1, np.int32)
    lut[pos + 1] = np.arange(1, len(pos) + 1)
    rows = []
    for i, k in enumerate(pos, start=1):
        rows.append({
            "frame": frame, "id": i, "score": round(float(det.score[k]), 5),
            "centroid": [round(float(v), 5) for v in np.asarray(det.centroid[k])],
            "diameter_m": round(float(det.diameter_hull[k]), 5),
            "diameter_bbox_m": round(float(det.diameter_bbox[k]), 5),
            "points": int(det.size[k]), "bbox": [int(v) for v in np.asarray(det.bbox_px[k])]})
    return rows, lut[seg]


def cmd_detect(args) -> int:
    import jax
    from tqdm.auto import tqdm

    from broccoli_jax.detect import detect

    model, config, source = _model_and_config(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    frames = _Frames(args.input)
    lines, n_det, t_det = [], 0, []
    for path, cloud in tqdm(frames, total=len(frames.paths), desc=f"detect ({config.method})",
                            unit="frame", disable=args.quiet):
        t0 = time.perf_counter()
        det = jax.device_get(detect(cloud, model, config))
        t_det.append(time.perf_counter() - t0)
        rows, labels = detection_rows(path.stem, det)
        with atomic_write(out / f"{path.stem}.labels.npy") as f:
            np.save(f, labels)
        lines.extend(json.dumps(r) for r in rows)
        n_det += len(rows)
    text = "".join(line + "\n" for line in lines).encode()
    with atomic_write(out / "detections.jsonl") as f:
        f.write(text)
    warm = f", {1e3 * float(np.median(t_det[1:])):.0f} ms per frame after the first" \
        if len(t_det) > 1 else ""
    print(f"{n_det} detections in {frames.summary()} ({source}, {config.method}{warm})")
    print(f"wrote {out / 'detections.jsonl'} and one <frame>.labels.npy per frame")
    return 0


def cmd_evaluate(args) -> int:
    from broccoli_jax.evaluate.detection import evaluate_frames
    from broccoli_jax.evaluate.metrics import summary

    model, config, source = _model_and_config(args)
    frames = _Frames(args.input)
    rec = evaluate_frames(frames.clouds(), model, config=config, scheme=_scheme(args),
                          batch=args.batch, min_gt_points=args.min_gt_points,
                          progress=not args.quiet, total=len(frames.paths))
    s = summary(rec, score_threshold=config.score_threshold)
    print(f"{source} ({config.method}) on {frames.summary()}; {s['n_gt']} ground-truth "
          f"instances of >= {args.min_gt_points} points")
    print(_table([{"P": s["precision"], "R": s["recall"], "F1": s["f1"], "AP@0.5": s["ap50"],
                   "mAP@[.5:.95]": s["map"], "mIoU": s["miou"],
                   "detections": s["n_detections"]}]))
    if args.json:
        s.update({"model": source, "method": config.method, "frames": len(frames.paths),
                  "skipped": frames.skipped})
        Path(args.json).write_text(json.dumps(s, indent=2))
        print(f"wrote {args.json}")
    return 0


def _common(s, *, model: bool):
    s.add_argument("--method", choices=("fec", "eac", "orgs", "oes"), default=None,
                   help="clustering (default: the model's; oes for train)")
    s.add_argument("--filter-radius", type=float, default=None,
                   help="sphere filter radius in metres (0 = off; default: the model's, "
                   "0.84 for train)")
    if model:
        s.add_argument("--model", default=None,
                       help="model file from `train` (default: the shipped model)")
        s.add_argument("--threshold", type=float, default=None,
                       help="score threshold for a detection (default: the model's, 0.5)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")


def _labels(s):
    s.add_argument("--first-instance-label", type=int, default=1,
                   help="label values >= N are instances (mOSD: 20); default 1")
    s.add_argument("--instance-divisor", type=int, default=1,
                   help="instance = label // D (mOSD: 10 merges an object's parts)")


def add_commands(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("train", help="fit the detector's SVM on labelled PCD frames")
    s.add_argument("inputs", nargs="+", help="labelled PCD files or folders of them")
    s.add_argument("--out", required=True, help="model file to write (.npz)")
    s.add_argument("--grid-search", action="store_true",
                   help="pick C and gamma by 5-fold grid search around the thesis's values")
    s.add_argument("--C", type=float, default=0.57665)
    s.add_argument("--gamma", type=float, default=0.410847)
    s.add_argument("--positive-iou", type=float, default=0.5,
                   help="a segment is broccoli when it overlaps a head by this IoU")
    _common(s, model=False)
    _labels(s)
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("detect", help="find broccoli heads in a PCD file or folder")
    s.add_argument("input", help="a PCD file or a folder of them (frames in name order)")
    s.add_argument("--out", required=True, help="output folder")
    _common(s, model=True)
    s.set_defaults(func=cmd_detect)

    s = sub.add_parser("evaluate", help="P, R, F1, AP and mAP on labelled PCD frames")
    s.add_argument("input", nargs="+", help="labelled PCD files or folders of them")
    s.add_argument("--json", default=None, help="also write the figures here")
    s.add_argument("--batch", type=int, default=8, help="frames per compiled batch")
    s.add_argument("--min-gt-points", type=int, default=200,
                   help="ground-truth instances with fewer visible points are not counted "
                   "(default 200, the smallest cluster the detector keeps)")
    _common(s, model=True)
    _labels(s)
    s.set_defaults(func=cmd_evaluate)
