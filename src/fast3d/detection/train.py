"""Training a built-in detector on ``(Frame, Boxes)`` samples (source ground truth or pseudo-labels).

Adam(W) with a one-cycle learning rate, the augmentations of Sec. 4.1 (GT sampling, flip,
rotation, world scaling), a checkpoint after every epoch and resume from it, the resolved config
(anchor sizes filled in from the labels' mean sizes) written as YAML beside the checkpoint, and a
run that is deterministic under the config's seed (epoch ``e`` draws from ``seed, e``, so a resumed
run continues exactly where it stopped). In front view the samples are cropped to the labels'
field of view (+-45 deg, Sec. 4.1) before training. A detector with a second stage may train it
alone for ``TrainConfig.refiner_epochs`` more epochs after the joint ones (the first stage frozen,
a fresh optimiser): it learns more slowly than the first stage, and such an epoch costs about a
fifth of a joint one.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ..errors import ConfigError
from ..geometry import count_points_in_boxes
from ..records import Boxes, Frame
from .augment import FrameGrounds, GTDatabase, augment, ground_function
from .checkpoint import CHECKPOINT, load_checkpoint, read_run_config, save_checkpoint
from .config import DetectorConfig, RefinerConfig, TrainConfig, config_to_dict, save_config
from .model import PillarDetector, check_config
from .voxelize import crop_boxes, crop_points, frame_points

#: the first stage's modules, the names ``TrainConfig.frozen`` takes
FIRST_STAGE = ("encoder", "backbone", "head")

#: anchor (l, w, h) and centre z (sensor frame, m) used for a class absent from the labels:
#: KITTI's mean sizes (PointPillars anchors) and heights below a 1.73 m high sensor.
DEFAULT_ANCHORS = {"Vehicle": ((3.9, 1.6, 1.56), -1.0), "Pedestrian": ((0.8, 0.6, 1.73), -0.6),
                   "Cyclist": ((1.76, 0.6, 1.73), -0.6)}


def resolve_device(device: str = "auto") -> torch.device:
    """``auto``: CUDA when available, else CPU; ``cuda`` without a GPU is a ConfigError."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise ConfigError(f"device must be auto, cpu or cuda, got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("device cuda requested but torch sees no CUDA GPU")
    return torch.device(device)


def prepare_sample(frame: Frame, boxes: Boxes, cfg: DetectorConfig) -> tuple[np.ndarray, Boxes]:
    """Crop a sample to the grid and training FOV; drop unknown classes and boxes without points."""
    fov = cfg.grid.train_fov_deg
    cloud = crop_points(frame_points(frame, cfg.grid), cfg.grid, fov)
    b = crop_boxes(boxes, cfg.grid, fov)
    b = b.select(np.isin(b.classes, cfg.classes))
    if len(b):
        n = count_points_in_boxes(cloud, b.boxes)
        b = b.with_(num_points=n.astype(np.int32)).select(n > 0)
    return cloud, b


def resolve_anchors(cfg: DetectorConfig, boxes: list[Boxes],
                    fallback_sizes: tuple | None = None) -> DetectorConfig:
    """Fill ``anchor_sizes`` / ``anchor_z`` with the labels' per-class mean size and height; a
    class without labels takes its ``fallback_sizes`` entry (a fine-tuning: the size its
    initial model had), else a default."""
    if cfg.anchor_sizes is not None and cfg.anchor_z is not None:
        return cfg
    allb = Boxes.concatenate(boxes) if boxes else Boxes.empty()
    sizes, zs = [], []
    for c, name in enumerate(cfg.classes):
        sel = allb.boxes[allb.classes == name]
        if len(sel):
            sizes.append(tuple(round(float(v), 3) for v in sel[:, 3:6].mean(0)))
            zs.append(round(float(sel[:, 2].mean()), 3))
        else:
            size, z = DEFAULT_ANCHORS.get(name, ((1.0, 1.0, 1.5), -0.8))
            known = fallback_sizes is not None and len(fallback_sizes) == len(cfg.classes)
            sizes.append(tuple(fallback_sizes[c]) if known else size)
            zs.append(z)
    return replace(cfg, anchor_sizes=cfg.anchor_sizes or tuple(sizes),
                   anchor_z=cfg.anchor_z or tuple(zs))


def _batches(n: int, size: int, rng: np.random.Generator) -> list[np.ndarray]:
    order = rng.permutation(n)
    return [order[i:i + size] for i in range(0, n, size)]


def weights_digest(weights: dict) -> str:
    """A short SHA-256 of a model's state dict (names and values): which model a fine-tuning
    started from, wherever its folder lies now."""
    h = hashlib.sha256()
    for k in sorted(weights):
        h.update(k.encode())
        h.update(weights[k].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def _check_same_start(out_dir: Path, state: dict, init: Path | None, digest: str | None) -> None:
    """Refuse to resume ``out_dir`` from another start than its checkpoint's (checkpoints
    written before ``init_digest`` existed resume either way)."""
    if "init_digest" not in state or state["init_digest"] == digest:
        return
    was = (f"fine-tuned from the model then at {state.get('init_from')}"
           if state["init_digest"] else "trained from scratch")
    now = f"from {init}" if init is not None else "from scratch"
    raise ConfigError(f"{out_dir}: its checkpoint was {was}, not {now}; use a new --out folder")


def _check_trainable(model: PillarDetector, cfg: TrainConfig, init: Path | None) -> None:
    """Refuse a ``cfg.frozen``, ``epochs`` or ``refiner_epochs`` that cannot train."""
    bad = sorted(set(cfg.frozen) - set(FIRST_STAGE))
    if bad:
        raise ConfigError(f"frozen: unknown part(s) {', '.join(bad)}; known: encoder, backbone, head")
    if cfg.epochs < 0 or cfg.refiner_epochs < 0 or cfg.epochs + cfg.refiner_epochs < 1:
        raise ConfigError(f"epochs {cfg.epochs}, refiner_epochs {cfg.refiner_epochs}: need >= 0 "
                          "each and >= 1 in all")
    if (cfg.frozen or cfg.epochs == 0) and init is None:
        what = "frozen" if cfg.frozen else "refiner_epochs without epochs"
        raise ConfigError(f"{what}: needs --init-from (frozen weights would stay random)")
    if model.refiner is None and len(set(cfg.frozen)) == 3:
        raise ConfigError("frozen: the whole first stage is frozen and there is no second stage "
                          "(detector.refiner.enabled) to train")
    if model.refiner is None and cfg.refiner_epochs:
        raise ConfigError("refiner_epochs: there is no second stage (detector.refiner.enabled) "
                          "to train")


def fine_tuned_refiner(saved: RefinerConfig, want: RefinerConfig) -> RefinerConfig:
    """The second stage a fine-tuning trains when the initial model has ``saved`` and the
    training config asks for ``want``: ``want`` where it can start from the model's weights (the
    model has none, and the refiner starts fresh; or the same width, ``channels``, without
    losing the IoU score, which may start fresh), else the model's own ``saved``."""
    if want.enabled and (not saved.enabled or (want.channels == saved.channels
                                               and want.iou_score >= saved.iou_score)):
        return want
    return saved


def _initial_weights(init_from: Path, cfg: TrainConfig, dev: torch.device) -> dict:
    """The model weights of the run folder ``init_from``, whose detector must be ``cfg``'s but
    for ``anchor_sizes``: the per-class mean sizes are a statistic of the training labels, not a
    weight (no tensor depends on them), so a fine-tuning may resolve them from its own labels;
    and but for the second stage where :func:`fine_tuned_refiner` takes the config's (its
    settings that hold no weight: refined classes, pooled points, margin, proposals, loss
    weight)."""
    saved = replace(read_run_config(init_from).detector, anchor_sizes=cfg.detector.anchor_sizes)
    saved = replace(saved, refiner=fine_tuned_refiner(saved.refiner, cfg.detector.refiner))
    if saved != cfg.detector:
        mine = config_to_dict(cfg)["detector"]
        theirs = config_to_dict(replace(cfg, detector=saved))["detector"]
        diff = sorted(k for k in mine if mine[k] != theirs.get(k))
        raise ConfigError(f"{init_from}: its detector differs from the training config's "
                          f"({', '.join(diff)}); start from its config.yaml")
    return load_checkpoint(init_from, map_location=dev)["model"]


class _Stage:
    """The optimiser of one part of a training: the ``epochs`` (``cfg.frozen`` left as it
    was) or, ``second``, the ``refiner_epochs`` (the whole first stage frozen); each has its
    own AdamW and one-cycle schedule."""

    def __init__(self, model: PillarDetector, cfg: TrainConfig, second: bool, steps: int):
        self.second = second
        names = FIRST_STAGE if second else tuple(dict.fromkeys(cfg.frozen))
        self.frozen = [getattr(model, name) for name in names]
        for m in self.frozen:
            m.requires_grad_(False)
        self.params = [p for n, p in model.named_parameters() if n.split(".")[0] not in names]
        lr, epochs = (cfg.refiner_lr, cfg.refiner_epochs) if second else (cfg.lr, cfg.epochs)
        self.opt = torch.optim.AdamW(self.params, lr=lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.OneCycleLR(
            self.opt, max_lr=lr, total_steps=max(epochs, 1) * steps, pct_start=0.4,
            div_factor=10.0)


def train_detector(train_samples: Iterable[tuple[Frame, Boxes]], cfg: TrainConfig,
                   out_dir: str | Path, device: str = "auto", resume: bool = True,
                   progress: bool = True, init_from: str | Path | None = None) -> Path:
    """Train a built-in detector into the run folder ``out_dir``.

    Args:
        train_samples: ``(Frame, Boxes)`` pairs, boxes in the sensor frame (ground truth or
            pseudo-labels); read once and cropped to the training field of view.
        cfg: training config (a :data:`~fast3d.detection.config.PRESETS` entry or loaded YAML).
        out_dir: run folder; receives ``config.yaml``, ``checkpoint.pt``, ``train_log.json``.
        device: ``auto`` | ``cpu`` | ``cuda``.
        resume: continue from ``out_dir/checkpoint.pt`` when it exists (same config required).
        progress: show a tqdm bar with loss and frames per second.
        init_from: a run folder whose model starts the training (fine-tuning; each FAST3D cycle
            re-trains the current model, Sec. 3.4) with a fresh optimiser and one-cycle schedule;
            its detector config must equal ``cfg.detector`` except for ``anchor_sizes`` (left
            ``None``, they are the new labels' class means). A resumed run keeps its own weights
            and must start from the same model (compared by :func:`weights_digest`, so the
            folders may have moved).
    Returns:
        ``out_dir`` (what :func:`~fast3d.detection.infer.load_detector` opens).
    Raises:
        ConfigError: no samples with boxes, a checkpoint of a different config (or initial
            model) in ``out_dir``, or an ``init_from`` of another detector.
    """
    out_dir = Path(out_dir)
    init = None if init_from is None else Path(init_from).resolve()
    if init is not None and not (init / CHECKPOINT).is_file():
        raise ConfigError(f"{init_from}: no {CHECKPOINT} to initialise from")
    digest = None
    dev = resolve_device(device)
    check_config(cfg.detector)
    prepared = [prepare_sample(f, b, cfg.detector) for f, b in train_samples]
    if not prepared or not any(len(b) for _, b in prepared):
        raise ConfigError(f"{out_dir}: no training sample has a box inside the grid / field of view")
    fallback = read_run_config(init).detector.anchor_sizes if init is not None else None
    cfg = replace(cfg, detector=resolve_anchors(cfg.detector, [b for _, b in prepared], fallback))
    grounds = FrameGrounds(cfg.detector) if cfg.augment.ground_aligned else None
    db = GTDatabase.build(prepared, cfg.augment.min_points, ground_function(cfg.detector)
                          if grounds else None) if cfg.augment.gt_sampling else None

    torch.manual_seed(cfg.seed)
    model = PillarDetector(cfg.detector).to(dev)
    _check_trainable(model, cfg, init)
    steps = math.ceil(len(prepared) / cfg.batch_size)
    start, history = 0, []
    state = load_checkpoint(out_dir, map_location=dev) \
        if resume and (out_dir / CHECKPOINT).is_file() else None
    if state is not None:
        if state["config"] != config_to_dict(cfg):
            raise ConfigError(f"{out_dir}: holds a checkpoint of a different config or training "
                              "set; use a new --out folder or resume=False")
        model.load_state_dict(state["model"])
        digest = None if init is None else weights_digest(_initial_weights(init, cfg, dev))
        _check_same_start(out_dir, state, init, digest)
        start, history = int(state["epoch"]), list(state["history"])
    elif init is not None:
        weights = _initial_weights(init, cfg, dev)
        fresh = {k: v for k, v in model.state_dict().items()  # a refiner added to the model
                 if k.startswith("refiner.") and k not in weights}
        model.load_state_dict({**weights, **fresh})
        digest = weights_digest(weights)
    stage = _Stage(model, cfg, start > cfg.epochs, steps)  # (the checkpoint's own optimiser)
    if state is not None:
        stage.opt.load_state_dict(state["optimizer"])
        stage.sched.load_state_dict(state["scheduler"])
    save_config(cfg, out_dir / "config.yaml")

    grid = cfg.detector.grid
    total = cfg.epochs + cfg.refiner_epochs
    for epoch in range(start, total):
        if epoch == cfg.epochs and not stage.second:
            stage = _Stage(model, cfg, True, steps)
        rng = np.random.default_rng([cfg.seed, epoch])
        torch.manual_seed(cfg.seed * 1000 + epoch)
        model.train()
        for m in stage.frozen:
            m.eval()
        batches = _batches(len(prepared), cfg.batch_size, rng)
        bar = _bar(len(prepared), f"epoch {epoch + 1}/{total}"
                   + (" (second stage)" if stage.second else ""), progress)
        sums, frames, t0 = {}, 0, time.perf_counter()
        for idx in batches:
            clouds, boxes = [], []
            for i in idx:
                g = grounds.for_frame(i, prepared[i][0]) if grounds else None
                cloud, b = augment(*prepared[i], cfg.augment, db, cfg.detector.classes, rng, g)
                clouds.append(crop_points(cloud, grid, None))
                boxes.append(crop_boxes(b, grid, None))
            losses = model.loss(clouds, boxes, first_stage=len(stage.frozen) < 3)
            stage.opt.zero_grad(set_to_none=True)
            if losses["total"].requires_grad:  # (not so with the first stage frozen and a batch
                # without a box of the classes or without a point in its proposals)
                losses["total"].backward()
                torch.nn.utils.clip_grad_norm_(stage.params, cfg.grad_clip)
            stage.opt.step()
            stage.sched.step()
            frames += len(idx)
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach()) * len(idx)
            if bar is not None:
                bar.update(len(idx))
                bar.set_postfix(loss=f"{float(losses['total'].detach()):.3f}",
                                fps=f"{frames / (time.perf_counter() - t0):.1f}")
        if bar is not None:
            bar.close()
        rec = {k: v / frames for k, v in sums.items()}
        rec.update(epoch=epoch + 1, frames_per_s=frames / (time.perf_counter() - t0))
        if stage.second:
            rec["second_stage_only"] = True
        history.append(rec)
        save_checkpoint(out_dir, {"epoch": epoch + 1, "model": model.state_dict(),
                                  "optimizer": stage.opt.state_dict(),
                                  "scheduler": stage.sched.state_dict(),
                                  "config": config_to_dict(cfg), "history": history,
                                  "init_from": str(init) if init else None,
                                  "init_digest": digest})
    return out_dir


def _bar(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="frame", leave=True)
