"""``broccoli-jax train``, ``detect`` and ``evaluate``: the chapter-3 detector on
users' own PCD files and folders."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from broccoli_jax.cli._format import (
    _table,
    fraction,
    nonneg_int,
    nonnegative,
    positive,
    positive_int,
    probability,
)
from broccoli_jax.io.atomic import atomic_write

__all__ = ["add_commands"]

# `train --method cnn`'s settings when not given. "cpu" is the best recipe measured on 2
# CPU cores (docs/results/table_4.md: width 8, 30 minutes a preset); "thesis" is the
# thesis's schedule, which in a CPU budget of minutes ends with nothing learned.
CNN_RECIPES = {
    "cpu": {"lr": 1e-3, "decay_every": 8, "crop": 256, "batch_norm": True, "instance_balance": 1.0},
    "thesis": {"lr": 1e-4, "decay_every": 200, "crop": 0, "batch_norm": False,
               "instance_balance": 0.0},
}


def _scheme(args):
    from broccoli_jax.segment.overlap import InstanceScheme

    return InstanceScheme(first=args.first_instance_label, divisor=args.instance_divisor)


def _overrides(config, args):
    changes = {}
    if getattr(args, "filter_radius", None) is not None:
        changes["filter_radius"] = None if args.filter_radius <= 0 else args.filter_radius
        if changes["filter_radius"] is not None and getattr(args, "soil_margin", None) is None:
            changes["soil_margin"] = None  # the sphere in place of the soil filter
    if getattr(args, "support_plane", None) is not None:
        changes["support_plane"] = None if args.support_plane <= 0 else args.support_plane
    if getattr(args, "soil_margin", None) is not None:
        changes["soil_margin"] = None if args.soil_margin <= 0 else args.soil_margin
    if getattr(args, "threshold", None) is not None:
        changes["score_threshold"] = args.threshold
    if getattr(args, "tta", False):
        if config.method != "cnn":
            raise ValueError(f"--tta is for --method cnn, not {config.method}")
        changes["tta"] = True
    return config.replace(**changes) if changes else config


def _method_name(config) -> str:
    """The method, and what is not the thesis's default (test-time augmentation, the
    size and shape features): what a run's header names."""
    return (config.method + (" + tta" if getattr(config, "tta", False) else "")
            + _features_note(config, ", "))


def _features_note(config, sep: str) -> str:
    """``sep`` + the feature set when it is not the thesis's VFH alone, else ''."""
    return {"vfh+shape": sep + "VFH + size and shape features",
            "points": sep + "a point classifier"}.get(getattr(config, "features", "vfh"), "")


def _classifier(args) -> str:
    """The shipped classifier a command without --model uses: --classifier, else the
    point classifier where one is shipped (OES), else the SVM."""
    chosen = getattr(args, "classifier", None)
    if chosen is None:
        return "points" if (args.method or "oes") == "oes" else "svm"
    return chosen


def _detector(args):
    """(the detector ``--model`` holds, or the shipped one, with the command's option
    overrides; a text naming where it came from)."""
    from broccoli_jax.classify import ModelError
    from broccoli_jax.cnn.detector import default_detector, load_detector

    if args.model is None:
        if args.method == "cnn":
            raise ModelError("--method cnn needs --model: train one with `broccoli-jax train "
                             "--method cnn FRAMES --out MODEL`")
        realtime = getattr(args, "realtime", False)
        points = _classifier(args) == "points"
        detector = default_detector(args.method or "oes", realtime=realtime,
                                    features="points" if points else "vfh")
        source = (f"default {detector.method}{' real-time' if realtime else ''}"
                  f"{' point classifier' if points else ''} model")
    else:
        if getattr(args, "classifier", None) is not None:
            raise ValueError("--classifier picks a shipped model; --model gives one (its "
                             "file records its classifier): pass one or the other")
        detector = load_detector(args.model)
        source = str(args.model)
        if args.method is not None and args.method != detector.method:
            kind = "a CNN model" if detector.method == "cnn" else \
                f"a model trained on {detector.method!r} segments"
            raise ModelError(f"{args.model}: {kind}; use it with --method {detector.method}, "
                             f"not --method {args.method}")
        if getattr(args, "realtime", False) and detector.config.decimate == 1:
            raise ModelError(f"{args.model}: a model trained on the full grid; --realtime "
                             "needs one trained with `broccoli-jax train --realtime` (a "
                             "real-time model detects in real time without the flag)")
    return dataclasses.replace(detector, config=_overrides(detector.config, args)), source


class _BagRef:
    """A bag frame where a PCD frame has its path: ``stem`` names its outputs."""

    def __init__(self, frame):
        self.stem, self.stamp_ns = frame.name, frame.stamp_ns

    def __str__(self) -> str:
        return f"{self.stem} (stamp {self.stamp_ns} ns)"


class _Frames:
    """Readable frames of the inputs (PCD files and folders, or one ROS bag and its
    ``topic``); unreadable ones are reported and counted."""

    def __init__(self, inputs, topic: str | None = None):
        from broccoli_jax.io import list_inputs
        from broccoli_jax.io.bag import frame_topic, is_bag

        inputs = [inputs] if isinstance(inputs, (str, Path)) else list(inputs)
        self.bag = None
        if any(is_bag(p) for p in inputs):
            if len(inputs) > 1:
                raise ValueError(f"{' '.join(map(str, inputs))}: a bag is read on its own; "
                                 "give one bag, or PCD files and folders")
            self.bag = Path(inputs[0])
            self.topic, self.total = frame_topic(self.bag, topic)
            self.paths = []
        else:
            if topic is not None:
                raise ValueError(f"--topic {topic} names a topic of a ROS bag; the input "
                                 "is PCD frames")
            self.paths = list_inputs(inputs)
            self.total = len(self.paths)
        self.skipped: list[str] = []
        self.read = 0  # frames read so far
        self.labelled = 0  # of them, frames with a labelled instance

    def row(self, ref, row: dict) -> dict:
        """A jsonl row of frame ``ref``, with its ``stamp_ns`` when it came from a bag."""
        return {**row, "stamp_ns": ref.stamp_ns} if self.bag is not None else row

    def _skip(self, err) -> None:
        from tqdm.auto import tqdm

        self.skipped.append(str(err))
        tqdm.write(f"skipping {err}", file=sys.stderr)  # on its own line, not the bar's

    def __iter__(self):
        if self.bag is not None:
            from broccoli_jax.io.bag import iter_bag

            stream = ((_BagRef(f), f.cloud)
                      for f in iter_bag(self.bag, self.topic, on_error=self._skip))
        else:
            from broccoli_jax.io import iter_inputs

            stream = iter_inputs(self.paths, on_error=self._skip)
        for ref, cloud in stream:
            self.read += 1
            self.labelled += bool(np.asarray(cloud.label).any())
            yield ref, cloud

    def warn_unlabelled(self, what: str) -> None:
        """A warning on stderr when no frame read carries labels (what ``what`` needs)."""
        if self.read and not self.labelled:
            print(f"warning: none of the {self.read} frames read carries instance labels "
                  f"(a label field with ids > 0): {what}", file=sys.stderr)

    def clouds(self):
        for _, cloud in self:
            yield cloud

    def summary(self) -> str:
        return f"{self.read} frames read, {len(self.skipped)} unreadable and skipped"


def cmd_train(args) -> int:
    from broccoli_jax.io.outputs import check_output_file

    check_output_file(args.out, example="model.npz")  # before the training
    if args.method == "cnn":
        return cmd_train_cnn(args)
    from broccoli_jax.detect import DetectorConfig, save_classifier, train_detector

    config = _overrides(DetectorConfig().with_method(args.method or "oes"), args)
    config = config.replace(features=args.features)
    if args.realtime:
        config = config.realtime()
    frames = _Frames(args.inputs, args.topic)
    t0 = time.perf_counter()
    try:
        model = train_detector(frames.clouds(), config=config, scheme=_scheme(args),
                               grid_search=args.grid_search, C=args.C, gamma=args.gamma,
                               positive_iou=args.positive_iou, steps=args.steps,
                               progress=not args.quiet, source=" ".join(str(p) for p in args.inputs))
    except ValueError as e:
        if frames.read and not frames.labelled:
            raise ValueError(f"none of the {frames.read} frames read carries instance "
                             "labels (a label field with ids > 0): train needs labelled "
                             "frames") from None
        raise ValueError(f"training failed: {e}") from None
    path = save_classifier(args.out, model)
    m = model.meta
    fitted = (f"a point classifier, {m['steps']} steps" if config.features == "points" else
              f"{m['n_support']} support vectors, C = {m['C']:.4g}, gamma = {m['gamma']:.4g}")
    print(f"trained a {config.method} model{_features_note(config, ' with ')} on "
          f"{m['n_train']} segments ({m['n_positive']} broccoli) from {frames.summary()}: "
          f"{fitted}, in {time.perf_counter() - t0:.1f} s; on its training segments "
          f"recall {m['train_recall']:.3f}, precision {m['train_precision']:.3f}")
    print(f"model written to {path}")
    if m["n_positive"] and not m["train_recall"] > 0:
        print(f"error: the model scores none of the {m['n_positive']} broccoli segments it "
              f"was trained on at or above the threshold ({config.score_threshold:g}): it "
              "finds no broccoli. Train on more labelled frames"
              + (", longer (--steps)" if config.features == "points" else "")
              + ", or check the labels (--first-instance-label, --instance-divisor)",
              file=sys.stderr)
        return 1
    return 0


def cmd_train_cnn(args) -> int:
    """Prepares the frames, splits them as the thesis (75/25, 25 % of training for
    validation), trains with checkpoints, reports the test split, writes the model."""
    import dataclasses

    import jax

    from broccoli_jax.cnn.infer import CNNDetectorConfig, save_cnn
    from broccoli_jax.cnn.model import CNNConfig

    if args.realtime:
        raise ValueError("--realtime is the feature detectors' (fec, eac, orgs, oes); the "
                         "CNN runs on the full grid")
    from broccoli_jax.cnn.train import TrainConfig, prepare, split_indices, train_cnn
    from broccoli_jax.evaluate.detection import evaluate_frames
    from broccoli_jax.evaluate.metrics import summary

    config = _overrides(CNNDetectorConfig(cnn=CNNConfig(width=args.width)), args)
    recipe = {k: v if getattr(args, k) is None else getattr(args, k)
              for k, v in CNN_RECIPES[args.recipe].items()}
    tc = TrainConfig(epochs=args.epochs, learning_rate=recipe["lr"],
                     decay_every=recipe["decay_every"], batch_size=args.batch_size,
                     crop=recipe["crop"] or None, patience=args.patience, minutes=args.minutes,
                     instance_balance=recipe["instance_balance"],
                     batch_norm=recipe["batch_norm"], head_crops=args.head_crops)
    frames = _Frames(args.inputs, args.topic)
    read = list(frames)
    if not read:
        raise ValueError(f"no readable frames in {' '.join(map(str, args.inputs))}")
    names = [str(p) for p, _ in read]
    clouds = [c for _, c in read]
    t0 = time.perf_counter()
    data = prepare(clouds, config=config, scheme=_scheme(args), names=names)
    tr, va, te = split_indices(len(data), seed=args.seed, test=args.test_fraction)
    out = Path(args.out)
    ckpt = Path(args.checkpoint) if args.checkpoint else out.with_name(out.name + ".ckpt")
    print(f"{frames.summary()}: {len(tr)} train, {len(va)} validation, {len(te)} test "
          f"frames; checkpoints in {ckpt}/ (rerun the same command to resume)")
    model, rec = train_cnn(jax.random.key(args.seed), data.take(tr), data.take(va),
                           config=config, tc=tc,
                           checkpoint_dir=ckpt, progress=not args.quiet,
                           source=" ".join(str(p) for p in args.inputs))
    meta = dict(model.meta, method="cnn", test_frames=[names[i] for i in te])
    if len(te):
        rec_test = evaluate_frames([clouds[i] for i in te], model, config=config,
                                   scheme=_scheme(args), batch=args.eval_batch,
                                   min_gt_points=args.min_gt_points)
        s = summary(rec_test, score_threshold=config.score_threshold)
        meta["test"] = {k: s[k] for k in ("precision", "recall", "f1", "ap50", "map", "miou",
                                          "n_gt")}
        print(_table([{"test frames": len(te), "P": s["precision"], "R": s["recall"],
                       "F1": s["f1"], "AP@0.5": s["ap50"], "mAP@[.5:.95]": s["map"],
                       "mIoU": s["miou"]}]))
    model = dataclasses.replace(model, info=json.dumps(meta, sort_keys=True))
    path = save_cnn(out, model)
    print(f"trained a width-{args.width} CNN for {rec['epochs_run']} epochs ({rec['stopped']}; "
          f"best epoch {rec['best_epoch']}, validation IoU {rec['best_val_iou']:.3f}) in "
          f"{time.perf_counter() - t0:.0f} s; model written to {path}")
    if len(va) and not rec["best_val_iou"] > 0:
        print(f"error: the validation IoU stayed {rec['best_val_iou']:.3f} for "
              f"{rec['epochs_run']} epochs: the model finds no broccoli. Train longer "
              "(--minutes, --epochs), on more labelled frames, or check the labels "
              "(--first-instance-label, --instance-divisor)", file=sys.stderr)
        return 1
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
            # One meaning everywhere (tracks.jsonl, field_map.csv): the extent along the
            # sensor's x, which measured the presets' heads best (docs/results/harvest.md:
            # 2.1 cm mean error against the hull's 4.2-5.0).
            "diameter_m": round(float(det.diameter_bbox[k]), 5),
            "diameter_hull_m": round(float(det.diameter_hull[k]), 5),
            "points": int(det.size[k]), "bbox": [int(v) for v in np.asarray(det.bbox_px[k])]})
    return rows, lut[seg]


def cmd_detect(args) -> int:
    import jax
    from tqdm.auto import tqdm

    from broccoli_jax.io.outputs import OutputFolder, check_output_folder

    out = Path(args.out)
    check_output_folder(out, overwrite=args.overwrite)  # before the work, not after it
    detector, source = _detector(args)
    config = detector.config
    frames = _Frames(args.input, args.topic)
    from broccoli_jax.detect.pipeline import filter_check

    lines, n_det, t_det, n_read, n_touch, thin = [], 0, [], 0, 0, []
    folder = OutputFolder(out, overwrite=args.overwrite)
    with folder as work:
        for path, cloud in tqdm(frames, total=frames.total,
                                desc=f"detect ({_method_name(config)})", unit="frame",
                                disable=args.quiet):
            t0 = time.perf_counter()
            det = jax.device_get(detector.detect(cloud))
            t_det.append(time.perf_counter() - t0)
            rows, labels = detection_rows(path.stem, det)
            kept, touching = filter_check(cloud, det, config)
            for r, k in zip(rows, np.flatnonzero(np.asarray(det.positive)), strict=True):
                r["touches_filter"] = bool(touching[k])
            n_touch += sum(r["touches_filter"] for r in rows)
            if kept < 0.05:
                thin.append(path.stem)
            np.save(work / f"{path.stem}.labels.npy", labels)
            lines.extend(json.dumps(frames.row(path, r)) for r in rows)
            n_det += len(rows)
            n_read += 1
        if not n_read:
            raise ValueError(f"{args.input}: no frame could be read ({frames.summary()}); "
                             "nothing written")
        (work / "detections.jsonl").write_text("".join(line + "\n" for line in lines))
    warm = f", {1e3 * float(np.median(t_det[1:])):.0f} ms per frame after the first" \
        if len(t_det) > 1 else ""
    print(f"{n_det} detections in {frames.summary()} ({source}, {_method_name(config)}{warm})")
    radius = getattr(config, "filter_radius", None)
    soil = getattr(config, "soil_margin", None)
    which = " and ".join(([f"the sphere filter's radius ({radius:g} m)"] if radius else [])
                         + ([f"the soil filter's cut ({soil:g} m above the soil)"] if soil
                            else []))
    hint = ("Is the camera higher than the filter assumes? Try a larger --filter-radius, "
            "or --filter-radius 0 --soil-margin 0.03 (a filter that finds the soil)"
            if radius else "Try a smaller --soil-margin")
    if n_touch:
        print(f"warning: {n_touch} of the {n_det} detections reach {which} "
              f"(\"touches_filter\" in detections.jsonl): part of those heads may lie "
              f"beyond it. {hint}", file=sys.stderr)
    if thin:
        print(f"warning: the distance filters ({which}) kept under 5% of the points of "
              f"{len(thin)} frame(s) (first: {thin[0]}): the crop may lie beyond them. "
              f"{hint}", file=sys.stderr)
    print(f"wrote {out / 'detections.jsonl'} and one <frame>.labels.npy per frame")
    if folder.replaced:
        print(f"replaced the {len(folder.replaced)} files of an earlier run in {out}")
    return 0


def cmd_evaluate(args) -> int:
    from broccoli_jax.evaluate.detection import evaluate_frames
    from broccoli_jax.evaluate.metrics import summary

    if args.json:
        from broccoli_jax.io.outputs import check_output_file

        check_output_file(args.json, flag="--json", example="figures.json")  # before the work
    detector, source = _detector(args)
    config = detector.config
    frames = _Frames(args.input, args.topic)
    if not args.quiet:
        print(f"evaluating {frames.total} frames (the first batch compiles the "
              "detector: tens of seconds on a CPU)", file=sys.stderr)
    rec = evaluate_frames(frames.clouds(), detector, scheme=_scheme(args),
                          batch=args.batch, min_gt_points=args.min_gt_points,
                          progress=not args.quiet, total=frames.total)
    frames.warn_unlabelled("every detection counts as a false positive and recall has "
                           "no heads to find")
    s = summary(rec, score_threshold=config.score_threshold)
    print(f"{source} ({_method_name(config)}) on {frames.summary()}; {s['n_gt']} ground-truth "
          f"instances of >= {args.min_gt_points} points; a detection matches an instance "
          "when their point masks overlap by IoU >= 0.5 (`track` matches image boxes, so "
          "its figures differ)")
    print(_table([{"P": s["precision"], "R": s["recall"], "F1": s["f1"], "AP@0.5": s["ap50"],
                   "mAP@[.5:.95]": s["map"], "mIoU": s["miou"],
                   "detections": s["n_detections"]}]))
    if args.json:
        s.update({"model": source, "method": config.method, "frames": frames.read,
                  "skipped": frames.skipped,
                  "matching": "segment masks at IoU >= 0.5 (0.50:0.95 for mAP)"})
        with atomic_write(args.json) as f:
            f.write(json.dumps(s, indent=2).encode())
        print(f"wrote {args.json}")
    return 0


def _common(s, *, model: bool):
    s.add_argument("--topic", default=None,
                   help="with a ROS bag as input: the topic of its frames (PointCloud2, or "
                   "a depth Image with its CameraInfo); default: the bag's only such topic")
    s.add_argument("--method", choices=("fec", "eac", "orgs", "oes", "cnn"), default=None,
                   help="clustering, or cnn for the learned detector (default: the "
                   "model's; oes for train)")
    s.add_argument("--filter-radius", type=nonnegative, default=None, metavar="R",
                   help="the thesis's sphere filter: drop the points farther than R "
                   "metres, in place of the soil filter unless --soil-margin is given too "
                   "(0 = no sphere; default: the model's; none for train)")
    s.add_argument("--soil-margin", type=nonnegative, default=None, metavar="MARGIN",
                   help="find each frame's soil (a plane through its farthest points) and "
                   "drop it and the points within MARGIN metres above it; follows the "
                   "camera's height and tilt, no radius to set (0 = off; default: the "
                   "model's; 0.03 for train; not in the thesis)")
    s.add_argument("--support-plane", type=nonnegative, default=None, metavar="MARGIN",
                   help="fit the frame's dominant plane (a table) and drop the points "
                   "within MARGIN metres above it and all beyond it (0 = off; default: "
                   "the model's, off for train; not in the thesis)")
    if model:
        s.add_argument("--model", default=None,
                       help="model file from `train` (default: the shipped model)")
        s.add_argument("--classifier", choices=("svm", "points"), default=None,
                       help="without --model: the shipped point classifier (OES; better "
                       "across fields, docs/results/out_of_range.md), or the shipped SVM "
                       "on VFH with the sphere filter (the thesis's); default points for "
                       "OES, svm for the other clusterings")
        s.add_argument("--threshold", type=probability, default=None,
                       help="score threshold for a detection (default: the model's, 0.5)")
        s.add_argument("--tta", action="store_true",
                       help="--method cnn: average the probabilities of each frame and of it "
                       "turned 180 degrees (2x the network's time; not in the thesis)")
    s.add_argument("--realtime", action="store_true",
                   help="the real-time detector: every 2nd row and column "
                   "(DetectorConfig.realtime; train: the model carries it; detect, "
                   "track: the shipped real-time model, or refuse a full-grid --model)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")


def _labels(s):
    s.add_argument("--first-instance-label", type=positive_int, default=1,
                   help="label values >= N are instances (mOSD: 20); default 1")
    s.add_argument("--instance-divisor", type=positive_int, default=1,
                   help="instance = label // D (mOSD: 10 merges an object's parts)")


def add_commands(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("train", help="fit the detector's SVM on labelled PCD frames")
    s.add_argument("inputs", nargs="+", help="labelled PCD files or folders of them, or a ROS "
                   "bag (its PointCloud2 carrying a label field)")
    s.add_argument("--out", required=True, help="model file to write (.npz)")
    s.add_argument("--grid-search", action="store_true",
                   help="pick C and gamma by 5-fold grid search around the thesis's values")
    s.add_argument("--C", type=positive, default=0.57665)
    s.add_argument("--gamma", type=positive, default=0.410847)
    s.add_argument("--positive-iou", type=probability, default=0.5,
                   help="a segment is broccoli when it overlaps a head by this IoU")
    s.add_argument("--features", choices=("vfh", "vfh+shape", "points"), default="points",
                   help="what the classifier reads per segment: 'points', a lattice of "
                   "the segment's points and 6 size/shape numbers (a point classifier, "
                   "flax; past the thesis; the default), the thesis's 263 VFH bins (an "
                   "SVM), or those and the 6 numbers (an SVM)")
    s.add_argument("--steps", type=positive_int, default=2000,
                   help="training steps of the point classifier (--features points; "
                   "256 segments a step); default 2000")
    g = s.add_argument_group("--method cnn")
    g.add_argument("--epochs", type=positive_int, default=400, help="most epochs (default 400)")
    g.add_argument("--width", type=positive_int, default=8,
                   help="channels of the first block: 8 trains on a CPU, 64 is the "
                   "thesis's VGG16 size (default 8)")
    g.add_argument("--recipe", choices=tuple(CNN_RECIPES), default="cpu",
                   help="the training settings below when not given: cpu, the best measured "
                   "on 2 CPU cores (lr 1e-3, decay every 8, 256 px crops, batch norm, "
                   "heads balanced); thesis, the thesis's (lr 1e-4, decay every 200, whole "
                   "frames, no batch norm, class weights only). Default cpu")
    g.add_argument("--lr", type=positive, default=None,
                   help="Adam's initial learning rate, x 0.7 every --decay-every epochs")
    g.add_argument("--decay-every", type=positive_int, default=None,
                   help="epochs between the x 0.7 steps of the learning rate (a 30-minute "
                   "CPU run is ~50 epochs)")
    g.add_argument("--instance-balance", type=float, default=None, metavar="A",
                   help="weigh a head of n points (m / max(n, 200))^A in the loss, so "
                   "small heads count as large ones (1 = every head alike; 0: class "
                   "weights only)")
    g.add_argument("--batch-norm", action=argparse.BooleanOptionalAction, default=None,
                   help="train with a BatchNorm after each convolution (SegNet's; not in "
                   "the thesis's VGG16), folded into the weights of the model written")
    g.add_argument("--batch-size", type=positive_int, default=4)
    g.add_argument("--crop", type=nonneg_int, default=None,
                   help="train on random CROP x CROP windows (a multiple of 16; 0 = whole "
                   "frames)")
    g.add_argument("--head-crops", type=probability, default=0.0, metavar="P",
                   help="place this share of the --crop windows on a head pixel drawn at "
                   "random (for fields whose heads are few pixels; default 0: uniform)")
    g.add_argument("--patience", type=positive_int, default=20,
                   help="stop after this many epochs without a lower validation loss")
    g.add_argument("--minutes", type=positive, default=None, help="wall-time budget")
    g.add_argument("--test-fraction", type=fraction, default=0.25,
                   help="frames held out for the test figures (thesis 0.25)")
    g.add_argument("--checkpoint", default=None,
                   help="checkpoint folder (default: OUT.ckpt); a rerun resumes from it, "
                   "and with more --epochs or --minutes extends the run (fewer are refused)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--eval-batch", type=positive_int, default=4)
    g.add_argument("--min-gt-points", type=nonneg_int, default=200)
    _common(s, model=False)
    _labels(s)
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("detect", help="find broccoli heads in a PCD file or folder")
    s.add_argument("input", help="a PCD file, a folder of them (frames in name order), or a "
                   "ROS bag (.bag, a ROS 2 bag folder, .mcap; frames in message order)")
    s.add_argument("--out", required=True, help="output folder: it receives the run whole "
                   "when it finishes; an earlier run's files there are replaced")
    s.add_argument("--overwrite", action="store_true", help="write into an --out that holds "
                   "files this tool did not write (they are kept)")
    _common(s, model=True)
    s.set_defaults(func=cmd_detect)

    s = sub.add_parser("evaluate", help="P, R, F1, AP and mAP on labelled PCD frames")
    s.add_argument("input", nargs="+", help="labelled PCD files or folders of them, or a ROS "
                   "bag (its PointCloud2 carrying a label field)")
    s.add_argument("--json", default=None, help="also write the figures here")
    s.add_argument("--batch", type=positive_int, default=8, help="frames per compiled batch")
    s.add_argument("--min-gt-points", type=nonneg_int, default=200,
                   help="ground-truth instances with fewer visible points are not counted "
                   "(default 200, the smallest cluster the detector keeps)")
    _common(s, model=True)
    _labels(s)
    s.set_defaults(func=cmd_evaluate)
