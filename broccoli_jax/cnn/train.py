"""Training the segmentation CNN (thesis §4.4): Adam, learning rate 1e-4 x 0.7 every 200
epochs, early stopping on the validation loss, resumable checkpoints.

Class imbalance: the loss is cross-entropy over the pixels that have a point, each
class weighted by ``N / (2 N_c)`` from the training frames' pixel counts (sklearn's
"balanced" rule), so broccoli pixels (~5-15 % of a frame) weigh as much in total as
background ones. Optionally (``TrainConfig.instance_balance = a > 0``, not in the
thesis) heads are balanced too: a pixel of a head of ``n`` points weighs ``(m /
max(n, 200)) ** a`` times its class weight, ``m`` chosen so that the broccoli pixels'
total weight is unchanged. With ``a = 1`` every head of 200 or more points weighs the
same in the loss whatever its size, so small and mostly hidden heads, which the
instance metrics count as much as large ones, are not drowned by the large ones.
Where heads are few pixels (spain's: class weight 62, ``experiments.field_heads``), ``TrainConfig.head_crops``
places that share of the training crops on a head pixel drawn at random (nnU-Net's
foreground oversampling), so more of each step's pixels are heads. The class weights'
correction at inference stays as it is: placing crops changes which patches the
network sees, not the labels of a patch (a covariate shift, not a label shift);
dividing the odds by the crops' excess of broccoli as well
cut spain's F1 from 0.79 to 0.36.

Batch normalisation (``TrainConfig.batch_norm``, not in the thesis): the network is
trained with a BatchNorm after each convolution (``SegNet(..., batch_norm=True)``), and
validated, kept and saved with the running statistics folded into the convolutions
(``fold_batch_norm``): the model file is the plain network's.

Checkpoints: one msgpack file (``flax.serialization``: arrays and numbers, no code)
holding the parameters, the Adam state, the best parameters so far, the PRNG key and
the epoch, plus the run's metadata (configs, data split, history) as JSON inside the
same file, written atomically after every epoch: an interrupted run resumes where the
last complete epoch left it, and a half-written checkpoint never replaces a good one.
A readable copy of the metadata is written beside it (``checkpoint.json``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization

from broccoli_jax.cnn.augment import augment
from broccoli_jax.cnn.infer import CNNDetectorConfig, CNNModel, logits, surface_input
from broccoli_jax.cnn.model import SegNet, apply_padded, cnn_input, fold_batch_norm, init_segnet
from broccoli_jax.io.atomic import atomic_write
from broccoli_jax.segment.overlap import GT_CAPACITY, InstanceScheme, instance_map
from broccoli_jax.types import Cloud

__all__ = ["TrainConfig", "TrainingData", "prepare", "split_indices", "class_weights",
           "head_weights", "crop_origin", "train_cnn", "learning_rate_schedule",
           "CheckpointError",
           "checkpoint_budget", "exceeds", "trained_settings", "BUDGET"]

CHECKPOINT = "checkpoint.msgpack"


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed: unreadable, or from a different run."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training settings (thesis §4.4 where it gives them).

    Attributes:
      epochs: most passes over the training frames.
      learning_rate: Adam's initial rate (thesis 1e-4).
      decay, decay_every: the rate is multiplied by ``decay`` every ``decay_every``
        epochs (thesis 0.7 every 200).
      batch_size: frames per step.
      crop: train on random ``crop x crop`` windows (a multiple of 16) of the augmented
        frames instead of whole frames: cheaper steps on a CPU; ``None`` = whole frames.
      patience: stop after this many epochs without a lower validation loss.
      augment: random rotation + translation (thesis §4.3.3).
      minutes: stop after this much wall time (the checkpoint keeps the best epoch).
      instance_balance: exponent ``a`` of the per-head weights (module docstring); 0 =
        class weights only, as the thesis.
      batch_norm: train with batch normalisation, folded away in the model
        (module docstring); the thesis's VGG16 has none.
      head_crops: share of the crops placed to hold a head pixel drawn at random
        (nnU-Net's foreground oversampling; needs ``crop``; 0 = uniform crops). For
        fields whose heads are a small share of the pixels (module docstring).
    """

    epochs: int = 400
    learning_rate: float = 1e-4
    decay: float = 0.7
    decay_every: int = 200
    batch_size: int = 4
    crop: int | None = None
    patience: int = 20
    augment: bool = True
    minutes: float | None = None
    instance_balance: float = 0.0
    batch_norm: bool = False
    head_crops: float = 0.0

    def __post_init__(self):
        if self.crop is not None and (self.crop < 16 or self.crop % 16):
            raise ValueError(f"crop must be a multiple of 16, got {self.crop}")
        if self.epochs < 1 or self.batch_size < 1 or self.decay_every < 1:
            raise ValueError("epochs, batch_size and decay_every must be >= 1")
        if not 0.0 <= self.instance_balance <= 2.0:
            raise ValueError(f"instance_balance must be in [0, 2], got {self.instance_balance}")
        if not 0.0 <= self.head_crops <= 1.0:
            raise ValueError(f"head_crops must be in [0, 1], got {self.head_crops}")
        if self.head_crops and self.crop is None:
            raise ValueError("head_crops places crops: it needs crop")


@dataclasses.dataclass
class TrainingData:
    """Frames ready for the network: xyz and normals f32[N, H, W, 3], ``instance``
    i32[N, H, W] (0 background, 1..G the frame's heads, only where there is a point),
    ``names`` [N]. ``target`` is the broccoli mask i32[N, H, W] (1 broccoli, 0 not)."""

    xyz: np.ndarray
    normals: np.ndarray
    instance: np.ndarray
    names: list[str]

    @property
    def target(self) -> np.ndarray:
        return (self.instance > 0).astype(np.int32)

    def head_points(self) -> np.ndarray:
        """i32[N, G + 1]: points of each frame's head 1..G (column 0: background)."""
        g = GT_CAPACITY + 1
        flat = self.instance.reshape(len(self), -1)
        return np.stack([np.bincount(f, minlength=g)[:g] for f in flat]).astype(np.int32)

    def take(self, idx) -> TrainingData:
        idx = np.asarray(idx, int)
        return TrainingData(self.xyz[idx], self.normals[idx], self.instance[idx],
                            [self.names[i] for i in idx])

    def __len__(self) -> int:
        return len(self.names)


@functools.partial(jax.jit, static_argnames=("scheme",))
def _prepare_one(xyz, label, config, *, scheme):
    xyz, nrm, _ = surface_input(xyz, config=config)
    inst = jnp.where(jnp.isfinite(xyz).all(-1), instance_map(label, scheme=scheme)[0], 0)
    return xyz, nrm, inst.astype(jnp.int32)


def prepare(frames: Sequence[Cloud], *, config: CNNDetectorConfig = CNNDetectorConfig(),
            scheme: InstanceScheme = InstanceScheme(), names: Sequence[str] | None = None,
            ) -> TrainingData:
    """Filter and normals of every frame (compiled once), and its head ids."""

    out = [jax.device_get(_prepare_one(jnp.asarray(c.xyz), jnp.asarray(c.label), config,
                                       scheme=scheme)) for c in frames]
    if not out:
        raise ValueError("no frames to train on")
    if len({o[0].shape for o in out}) != 1:
        raise ValueError(f"frames differ in size: {sorted({o[0].shape for o in out})}")
    xyz, nrm, inst = (np.stack(a) for a in zip(*out, strict=True))
    names = list(names) if names is not None else [f"frame {i}" for i in range(len(out))]
    return TrainingData(xyz, nrm, inst, names)


def split_indices(n: int, *, seed: int = 0, test: float = 0.25, val: float = 0.25):
    """The thesis's split of ``n`` frames: ``test`` of them for testing, and ``val`` of
    the rest for validation (75/25, then 25 % of training). Returns three sorted index
    arrays (train, val, test); train and val are never empty, test only when
    ``test == 0``."""
    need = 2 if test <= 0 else 3
    if n < need:
        raise ValueError(f"need at least {need} frames to split train/val"
                         f"{'' if test <= 0 else '/test'}, got {n}")
    perm = np.random.default_rng(seed).permutation(n)
    n_test = 0 if test <= 0 else min(max(1, round(test * n)), n - 2)
    n_val = min(max(1, round(val * (n - n_test))), n - n_test - 1)
    return (np.sort(perm[n_test + n_val:]), np.sort(perm[n_test:n_test + n_val]),
            np.sort(perm[:n_test]))


def class_weights(data: TrainingData) -> np.ndarray:
    """f32[2] weights ``N / (2 N_c)`` over the pixels that have a point."""
    fin = np.isfinite(data.xyz).all(-1)
    pos = int(np.sum(data.target[fin] == 1))
    neg = int(np.sum(fin)) - pos
    total = pos + neg
    return np.array([total / (2 * max(neg, 1)), total / (2 * max(pos, 1))], np.float32)


def head_weights(data: TrainingData, *, power: float, reference: TrainingData | None = None,
                 min_points: int = 200) -> np.ndarray:
    """f32[N, G + 1] factor on the class weight of each frame's head pixels (column 0,
    background: 1): ``(m / max(n, min_points)) ** power`` for a head of ``n`` points,
    ``m`` such that the broccoli pixels of ``reference`` (default ``data``: the training
    frames) keep their total weight. ``power = 0``: all ones."""
    n = data.head_points().astype(np.float64)
    out = np.ones_like(n)
    if power == 0:
        return out.astype(np.float32)
    ref = (data if reference is None else reference).head_points()[:, 1:].astype(np.float64)
    ref = ref[ref > 0]
    if ref.size == 0:
        return out.astype(np.float32)
    # sum_g n_g (m / max(n_g, k))^a = sum_g n_g  =>  m^a = sum n_g / sum n_g max(n_g, k)^-a
    m_a = ref.sum() / np.sum(ref * np.maximum(ref, min_points) ** -power)
    out[:, 1:] = m_a * np.maximum(n[:, 1:], min_points) ** -power
    return out.astype(np.float32)


def learning_rate_schedule(tc: TrainConfig, n_train: int):
    """optax schedule over steps: ``tc.learning_rate`` x ``tc.decay`` per completed
    ``tc.decay_every`` epochs of ``ceil(n_train / batch_size)`` steps (thesis §4.4)."""
    steps = max(1, -(-n_train // tc.batch_size))
    return optax.exponential_decay(tc.learning_rate, transition_steps=tc.decay_every * steps,
                                   decay_rate=tc.decay, staircase=True)


def _loss(params, x, inst, valid, weights, heads, cnn):
    """Weighted cross-entropy of the plain network; ``inst`` i32[B, H, W] head ids,
    ``heads`` f32[B, G + 1] their factors (``head_weights``)."""
    return _weighted_nll(logits(params, x, cnn=cnn), inst, valid, weights, heads)


def _bn_loss(params, stats, x, inst, valid, weights, heads, cnn):
    """``_loss`` of the batch-normalised network in training mode, and its updated
    running statistics."""
    z, new = apply_padded(SegNet(cnn, batch_norm=True),
                          {"params": params["params"], "batch_stats": stats}, x, train=True,
                          mutable=["batch_stats"])
    return _weighted_nll(z, inst, valid, weights, heads), new["batch_stats"]


def _plain(params, stats):
    """The plain network's variables: ``params`` as they are, or with the running
    statistics ``stats`` folded in (batch-normalised training)."""
    return params if stats is None else fold_batch_norm({"params": params["params"],
                                                         "batch_stats": stats})


def _weighted_nll(z, inst, valid, weights, heads):
    target = (inst > 0).astype(jnp.int32)
    logp = jax.nn.log_softmax(z, -1)
    nll = -jnp.take_along_axis(logp, target[..., None], -1)[..., 0]
    w = weights[target] * jax.vmap(lambda h, i: h[i])(heads, inst) * valid
    return jnp.sum(w * nll) / jnp.maximum(jnp.sum(w), 1e-6)


def crop_origin(key, inst, *, crop: int, head_crops: float = 0.0):
    """Top-left corner (row, col) of a ``crop`` x ``crop`` window of the grid ``inst``
    i32[H, W] (head ids, 0 background): uniform over the grid, or, with probability
    ``head_crops`` and when the grid has a head pixel, uniform over the windows that
    hold one head pixel drawn uniformly from them (so larger heads are chosen more)."""
    h, w = inst.shape
    ch, cw = min(crop, h), min(crop, w)
    r = jax.random.randint(key, (), 0, h - ch + 1)
    c = jax.random.randint(jax.random.fold_in(key, 1), (), 0, w - cw + 1)
    if not head_crops:
        return r, c
    k_px, k_r, k_c, k_use = (jax.random.fold_in(key, i) for i in range(2, 6))
    heads = (inst > 0).ravel()
    px = jax.random.categorical(k_px, jnp.where(heads, 0.0, -jnp.inf))
    pr, pc = px // w, px % w
    hr = jax.random.randint(k_r, (), jnp.maximum(pr - ch + 1, 0), jnp.minimum(pr, h - ch) + 1)
    hc = jax.random.randint(k_c, (), jnp.maximum(pc - cw + 1, 0), jnp.minimum(pc, w - cw) + 1)
    use = heads.any() & (jax.random.uniform(k_use) < head_crops)
    return jnp.where(use, hr, r), jnp.where(use, hc, c)


def _batch_input(key, xyz, nrm, inst, *, augmented: bool, crop: int | None, head_crops: float):
    """Augmented (and cropped) network inputs of a batch: x, head ids, valid."""
    keys = jax.random.split(key, xyz.shape[0])

    def one(k, xyz, nrm, inst):
        k_aug, k_crop = jax.random.split(k)
        if augmented:
            # Head ids travel with the grid as a label does (nearest neighbour).
            xyz, nrm, inst = augment(k_aug, xyz, nrm, inst)
        x = cnn_input(xyz, nrm)
        valid = jnp.isfinite(xyz).all(-1)
        if crop is not None:
            r, c = crop_origin(k_crop, inst, crop=crop, head_crops=head_crops)
            ch, cw = min(crop, inst.shape[0]), min(crop, inst.shape[1])
            x = jax.lax.dynamic_slice(x, (r, c, 0), (ch, cw, 6))
            inst = jax.lax.dynamic_slice(inst, (r, c), (ch, cw))
            valid = jax.lax.dynamic_slice(valid, (r, c), (ch, cw))
        return x, inst, valid

    return jax.vmap(one)(keys, xyz, nrm, inst)


def _optimizer(learning_rate):
    """Adam with its learning rate in the optimiser's state: the schedule's value is
    set each step (``train_cnn``), so one compiled step serves every schedule."""
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


@functools.partial(jax.jit, static_argnames=("cnn", "augmented", "crop", "head_crops"))
def _train_step(params, stats, opt_state, key, xyz, nrm, inst, weights, heads, lr, *,
                cnn, augmented, crop, head_crops):
    """One Adam step at learning rate ``lr`` (traced); compiled once per architecture,
    augmentation and crop, whatever the run."""
    x, t, valid = _batch_input(key, xyz, nrm, inst, augmented=augmented, crop=crop,
                               head_crops=head_crops)
    if stats is None:
        loss, grads = jax.value_and_grad(_loss)(params, x, t, valid, weights, heads, cnn)
    else:
        (loss, stats), grads = jax.value_and_grad(_bn_loss, has_aux=True)(
            params, stats, x, t, valid, weights, heads, cnn)
    opt_state.hyperparams["learning_rate"] = jnp.asarray(lr, jnp.float32)
    updates, opt_state = _optimizer(lr).update(grads, opt_state, params)
    return optax.apply_updates(params, updates), stats, opt_state, loss


@functools.partial(jax.jit, static_argnames=("cnn",))
def _eval_step(params, xyz, nrm, inst, weights, heads, *, cnn):
    x = cnn_input(xyz, nrm)
    valid = jnp.isfinite(xyz).all(-1)
    loss = _loss(params, x, inst, valid, weights, heads, cnn)
    # The detector's mask: probability >= 0.5 once the class weights are undone
    # (XLA computes the network once for both).
    pred = jnp.argmax(logits(params, x, cnn=cnn) - jnp.log(weights), -1) == 1
    truth = inst > 0
    inter = jnp.sum(pred & truth & valid)
    union = jnp.sum((pred | truth) & valid)
    return loss, inter, union


def _evaluate(params, data: TrainingData, weights, heads, batch: int, *, cnn):
    losses, inter, union = [], 0, 0
    for i in range(0, len(data), batch):
        sl = slice(i, i + batch)
        loss, a, b = _eval_step(params, data.xyz[sl], data.normals[sl], data.instance[sl],
                                weights, heads[sl], cnn=cnn)
        losses.append(float(loss) * len(data.names[sl]))
        inter, union = inter + int(a), union + int(b)
    return sum(losses) / len(data), inter / max(union, 1)


def _run_meta(key, config, tc, train, val, weights, source):
    return {"key": np.asarray(jax.random.key_data(key)).tolist(),
            "detector_config": config.to_dict(), "train_config": dataclasses.asdict(tc),
            "train_frames": train.names, "val_frames": val.names,
            "class_weights": [float(w) for w in weights], "source": source}


def _save_checkpoint(path: Path, state: dict, meta: dict) -> None:
    """The checkpoint, then a readable copy of its metadata beside it (``.json``; resuming
    reads only the checkpoint, so a crash between the two loses nothing)."""
    text = json.dumps(meta)
    state = dict(state, meta_json=np.frombuffer(text.encode(), np.uint8))
    with atomic_write(path) as f:
        f.write(serialization.to_bytes(state))
    with atomic_write(path.with_suffix(".json"), "w") as f:
        f.write(json.dumps(dict(meta, epoch=int(state["epoch"])), indent=1))


BUDGET = ("epochs", "minutes")  # the TrainConfig fields a resumed run may extend


def trained_settings(detector_config: dict | None, train_config: dict | None, *,
                     budget: bool = True) -> dict:
    """What a CNN's training depends on, from the ``to_dict`` / ``asdict`` of its
    CNNDetectorConfig and TrainConfig: {"detector_config", "train_config"}, with fields
    added since the dicts were written read as their defaults, the detector's ``tta``
    left out (how a model is run, not how it is trained), and the ``BUDGET`` fields left
    out too unless ``budget``."""
    tcd = {**dataclasses.asdict(TrainConfig()), **(train_config or {})}
    dcd = {**CNNDetectorConfig().to_dict(), **(detector_config or {})}
    return {"detector_config": {k: v for k, v in dcd.items() if k != "tta"},
            "train_config": {k: v for k, v in tcd.items() if budget or k not in BUDGET}}


def _identity(meta: dict, keys) -> dict:
    """What makes two runs the same run: every entry of the run's metadata, its configs
    as ``trained_settings`` without the budget, which a resumed run may extend."""
    out = {k: meta.get(k) for k in keys}
    out.update(trained_settings(out["detector_config"], out["train_config"], budget=False))
    return out


def _unusable(path: Path, e: Exception) -> CheckpointError:
    return CheckpointError(f"{path}: cannot resume from it ({type(e).__name__}: {e}); "
                           f"delete it or choose another checkpoint folder")


def _read_checkpoint(path: Path) -> tuple[dict, dict]:
    try:
        raw = serialization.msgpack_restore(path.read_bytes())
        meta = json.loads(bytes(np.asarray(raw.pop("meta_json"))).decode())
    except Exception as e:  # msgpack or JSON errors mean "not resumable"
        raise _unusable(path, e) from None
    return raw, meta


def checkpoint_budget(checkpoint_dir) -> dict | None:
    """The budget (``epochs``, ``minutes``) of the run whose checkpoint is in
    ``checkpoint_dir``, or None when there is none. A run resumed with the same or a
    larger budget extends it; ``train_cnn`` refuses one with a smaller budget
    (``exceeds``), which would return a model trained for longer than asked."""
    path = Path(checkpoint_dir) / CHECKPOINT
    if not path.exists():
        return None
    return _budget(_read_checkpoint(path)[1])


def _budget(meta: dict) -> dict:
    tcd = meta.get("train_config") or {}
    return {"epochs": tcd.get("epochs"), "minutes": tcd.get("minutes")}


def exceeds(budget: dict, tc: TrainConfig) -> bool:
    """Whether a checkpoint's ``budget`` (``checkpoint_budget``) is larger than ``tc``'s
    in epochs or minutes (None minutes: no time limit)."""
    def minutes(m):
        return float("inf") if m is None else m

    return (budget["epochs"] or 0) > tc.epochs or minutes(budget["minutes"]) > minutes(tc.minutes)


def _load_checkpoint(path: Path, template: dict, run: dict,
                     tc: TrainConfig) -> tuple[dict, dict]:
    raw, meta = _read_checkpoint(path)
    # Settings first: another run's state may not even fit this run's template.
    if _identity(meta, run) != _identity(run, run):
        raise CheckpointError(f"{path}: from a run with other settings or frames; delete it "
                              f"or choose another checkpoint folder")
    if exceeds(_budget(meta), tc):
        raise CheckpointError(f"{path}: from a run with a larger budget ({_budget(meta)}) than "
                              f"this one's (epochs {tc.epochs}, minutes {tc.minutes}): resuming "
                              f"it would return a model trained for longer than asked; delete "
                              f"it, choose another checkpoint folder, or ask for at least as much")
    try:
        state = serialization.from_state_dict(template, raw)
    except Exception as e:  # shape or key mismatches
        raise _unusable(path, e) from None
    return state, meta


def train_cnn(key, train: TrainingData, val: TrainingData, *,
              config: CNNDetectorConfig = CNNDetectorConfig(),
              tc: TrainConfig = TrainConfig(), checkpoint_dir=None, progress: bool = False,
              source: str = "") -> tuple[CNNModel, dict]:
    """Trains the CNN; returns the model of the epoch with the lowest validation loss and
    the run's record (history of loss / validation loss / validation IoU per epoch, why
    it stopped, seconds).

    Args:
      key: PRNG key of the run (initialisation, shuffling, augmentation).
      train, val: prepared frames (``prepare``); ``val`` drives early stopping.
      config: the detector the model is for (architecture, normals settings).
      tc: training settings.
      checkpoint_dir: folder for ``checkpoint.msgpack``; when it holds a checkpoint of
        the same run, training resumes from it.
    """
    weights = class_weights(train)
    heads_train = head_weights(train, power=tc.instance_balance)
    heads_val = head_weights(val, power=tc.instance_balance, reference=train)
    schedule = learning_rate_schedule(tc, len(train))
    steps_per_epoch = max(1, -(-len(train) // tc.batch_size))
    optimizer = _optimizer(tc.learning_rate)
    run = _run_meta(key, config, tc, train, val, weights, source)
    key, k_init = jax.random.split(key)
    init = init_segnet(k_init, cnn=config.cnn, batch_norm=tc.batch_norm)
    params = {"params": init["params"]}
    stats = init.get("batch_stats")  # None without batch_norm
    # "params" are what Adam trains; "best_params" are the plain network's (BN folded).
    state = {"params": params, "opt_state": optimizer.init(params),
             "best_params": _plain(params, stats),
             "key": jax.random.key_data(key), "epoch": 0, "best_val": np.inf, "bad_epochs": 0,
             "seconds": 0.0}
    if stats is not None:
        state["batch_stats"] = stats
    history: dict = {"loss": [], "val_loss": [], "val_iou": []}
    ckpt = None if checkpoint_dir is None else Path(checkpoint_dir) / CHECKPOINT
    if ckpt is not None and ckpt.exists():
        state, old = _load_checkpoint(ckpt, state, run, tc)
        history = old.get("history", history)
    w = jnp.asarray(weights)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=tc.epochs, initial=int(state["epoch"]), desc="train (cnn)",
                   unit="epoch")
    t0 = time.perf_counter() - float(state["seconds"])
    stopped = "epochs"
    while int(state["epoch"]) < tc.epochs:
        if int(state["bad_epochs"]) >= tc.patience:
            stopped = "early stopping"
            break
        if tc.minutes is not None and time.perf_counter() - t0 > 60 * tc.minutes:
            stopped = "time budget"
            break
        key = jax.random.wrap_key_data(jnp.asarray(state["key"]))
        key, k_perm, k_steps = jax.random.split(key, 3)
        order = np.asarray(jax.random.permutation(k_perm, len(train)))
        params, opt_state, losses = state["params"], state["opt_state"], []
        stats = state.get("batch_stats")
        for s, i in enumerate(range(0, len(order), tc.batch_size)):
            idx = np.sort(order[i:i + tc.batch_size])
            lr = float(schedule(int(state["epoch"]) * steps_per_epoch + s))
            params, stats, opt_state, loss = _train_step(
                params, stats, opt_state, jax.random.fold_in(k_steps, s), train.xyz[idx],
                train.normals[idx], train.instance[idx], w, heads_train[idx], lr,
                cnn=config.cnn, augmented=tc.augment, crop=tc.crop, head_crops=tc.head_crops)
            losses.append(float(loss))
        plain = _plain(params, stats)
        val_loss, val_iou = _evaluate(plain, val, w, heads_val, tc.batch_size, cnn=config.cnn)
        better = val_loss < float(state["best_val"])
        state = {"params": params, "opt_state": opt_state,
                 "best_params": plain if better else state["best_params"],
                 "key": jax.random.key_data(key), "epoch": int(state["epoch"]) + 1,
                 "best_val": val_loss if better else float(state["best_val"]),
                 "bad_epochs": 0 if better else int(state["bad_epochs"]) + 1,
                 "seconds": time.perf_counter() - t0}
        if stats is not None:
            state["batch_stats"] = stats
        history["loss"].append(float(np.mean(losses)))
        history["val_loss"].append(val_loss)
        history["val_iou"].append(val_iou)
        if ckpt is not None:
            _save_checkpoint(ckpt, state, dict(run, history=history))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{history['loss'][-1]:.4f}", val_loss=f"{val_loss:.4f}",
                            val_iou=f"{val_iou:.3f}")
    if bar is not None:
        bar.close()
    best = int(np.argmin(history["val_loss"])) + 1 if history["val_loss"] else 0
    record = {"epochs_run": int(state["epoch"]), "best_epoch": best, "stopped": stopped,
              "seconds": round(float(state["seconds"]), 1), "history": history,
              "best_val_loss": float(state["best_val"]),
              "best_val_iou": history["val_iou"][best - 1] if best else None}
    meta = dict(run, **record)
    return CNNModel(params=state["best_params"], info=json.dumps(meta, sort_keys=True)), record
