"""Inference of a trained built-in detector (Sec. 3.1's vanilla detector ``Phi_src``).

:func:`load_detector` opens a training run folder (checkpoint + resolved config YAML) and returns
a :class:`BuiltinDetector`, a :class:`~fast3d.detection.interface.Detector` that crops each frame
to the grid and, in front view, to the detection field of view (+-60 deg, Sec. 4.1), runs the
network in batches and returns boxes in the sensor frame. A run folder with a
``calibration.json`` (:mod:`.calibration`, fitted on labelled source frames by
:func:`calibrate_run`) has its scores calibrated, unless ``load_detector(..., calibrated=False)``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..records import Boxes, Frame
from .calibration import (CalibrationConfig, ScoreCalibration, fit_calibration, load_calibration,
                          save_calibration)
from .checkpoint import load_checkpoint, read_run_config
from .config import TrainConfig
from .model import PillarDetector
from .train import resolve_device
from .voxelize import crop_points, frame_points


class BuiltinDetector:
    """A trained :class:`PillarDetector` behind the :class:`Detector` interface.

    Args:
        model: the network (its weights are used as they are).
        cfg: the run's resolved config.
        batch_size: frames per forward pass.
        fov_deg: detection half-angle in front view (default: the config's ``detect_fov_deg``).
        calibration: per-class score calibration applied to every output (``None``: raw scores).
    """

    def __init__(self, model: PillarDetector, cfg: TrainConfig, batch_size: int = 4,
                 fov_deg: float | None = None, calibration: ScoreCalibration | None = None):
        self.model = model.eval()
        self.cfg = cfg
        self.calibration = calibration
        self.batch_size = batch_size
        self.fov_deg = cfg.detector.grid.detect_fov_deg if fov_deg is None else fov_deg

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def detect(self, frames: list[Frame]) -> list[Boxes]:
        grid = self.cfg.detector.grid
        out: list[Boxes] = []
        for i in range(0, len(frames), self.batch_size):
            clouds = [crop_points(frame_points(f, grid), grid, self.fov_deg)
                      for f in frames[i:i + self.batch_size]]
            out.extend(self.model.predict(clouds))
        if self.calibration is not None:
            out = [self.calibration.apply_boxes(b) for b in out]
        return out


def load_detector(run_dir: str | Path, device: str = "auto", batch_size: int = 4,
                  calibrated: bool = True) -> BuiltinDetector:
    """The built-in detector trained into ``run_dir`` (``config.yaml`` + ``checkpoint.pt``), with
    the run's score calibration (``calibration.json``) applied when present and ``calibrated``."""
    dev = resolve_device(device)
    cfg = read_run_config(run_dir)
    state = load_checkpoint(run_dir, map_location=dev)
    model = PillarDetector(cfg.detector)
    model.load_state_dict(state["model"])
    cal = load_calibration(run_dir) if calibrated else None
    return BuiltinDetector(model.to(dev).fuse_for_inference(), cfg, batch_size=batch_size,
                           calibration=cal)


def calibrate_run(run_dir: str | Path, samples, cfg: CalibrationConfig | None = None,
                  device: str = "auto", batch_size: int = 4) -> ScoreCalibration:
    """Fit the score calibration of the model in ``run_dir`` on labelled ``samples`` (``(Frame,
    Boxes)`` pairs of held-out *source* data, sensor frame) and save it as
    ``<run>/calibration.json``; later :func:`load_detector` calls apply it."""
    det = load_detector(run_dir, device=device, batch_size=batch_size, calibrated=False)
    pairs = list(samples)
    if not pairs:
        from ..errors import ConfigError
        raise ConfigError(f"{run_dir}: no labelled frames to calibrate on")
    pred = det.detect([f for f, _ in pairs])  # batched by the detector
    cal = fit_calibration(pred, [b for _, b in pairs], cfg)
    save_calibration(cal, run_dir)
    return cal


def detect_sequence(detector, frames_iter, tta=None, batch_size: int = 4) -> list[Boxes]:
    """Detections of every frame of a sequence (sensor frame), with ``num_points`` filled in.

    Args:
        detector: any :class:`~fast3d.detection.interface.Detector`.
        frames_iter: the sequence's frames, in order.
        tta: a :class:`~fast3d.detection.tta.TTAConfig` to detect with test-time augmentation.
        batch_size: frames handed to the detector at once.
    """
    from ..geometry import count_points_in_boxes
    from .tta import detect_tta

    out: list[Boxes] = []
    batch: list[Frame] = []

    def flush():
        dets = detector.detect(batch) if tta is None else detect_tta(detector, batch, tta)
        for f, d in zip(batch, dets):
            n = count_points_in_boxes(f.xyz, d.boxes).astype("int32")
            out.append(d.with_(num_points=n))
        batch.clear()

    for frame in frames_iter:
        batch.append(frame)
        if len(batch) == batch_size:
            flush()
    if batch:
        flush()
    return out


SETTINGS_FILE = "detect.json"
"""the settings a detection folder was written with (:func:`detect_dataset`)"""


def detection_record(tta=None, settings: dict | None = None) -> dict:
    """What ``detect.json`` holds: ``settings`` (e.g. :func:`fast3d.artifacts.model_identity`)
    and the TTA settings (``None``: one scale); the ``tightest`` merge's settings only where it
    merges, so a folder written before they existed still resumes."""
    from dataclasses import asdict
    rec = None if tta is None else asdict(tta)
    if rec is not None and rec["merge"] == "nms":
        for key in ("merge", "tight_share", "tight_floor", "tight_min_score"):
            rec.pop(key)
    return {**(settings or {}), "tta": rec}


def check_detection_folder(out_dir: str | Path, ids: list[str], record: dict,
                           overwrite: bool) -> list[Path]:
    """Whether ``out_dir`` may take detections of sequences ``ids`` made with ``record``; returns
    the files an overwrite must remove first (those written with other settings), and raises a
    one-line :class:`~fast3d.errors.ConfigError` where the folder holds files of other
    settings and ``overwrite`` is off, or where an overwrite would keep some of them."""
    from ..artifacts import settings_changes
    from ..errors import ConfigError

    out_dir = Path(out_dir)
    written = sorted(out_dir.glob("*.npz")) if out_dir.is_dir() else []
    changed = settings_changes(out_dir / SETTINGS_FILE, record)
    if not written or changed == []:
        return []
    why = (f"{SETTINGS_FILE} records other settings ({', '.join(changed)})" if changed
           else f"{SETTINGS_FILE} is missing or unreadable (written by an older fast3d?)")
    n = f"{len(written)} detection file{'s' if len(written) != 1 else ''}"
    if not overwrite:
        raise ConfigError(f"{out_dir}: holds {n}, but {why}; redo them with overwrite "
                          "(--overwrite) or use another output folder")
    stale = sorted({p.stem for p in written} - set(ids))
    if stale:
        raise ConfigError(f"{out_dir}: an overwrite of the requested sequences would keep "
                          f"{len(stale)} others made with the old settings "
                          f"({', '.join(stale[:3])}{', ...' if len(stale) > 3 else ''}); detect "
                          "every sequence or use another output folder")
    return written


def detect_dataset(detector, data: str | Path, out_dir: str | Path, tta=None,
                   sequences: list[str] | None = None, batch_size: int = 4, overwrite: bool = False,
                   progress=None, settings: dict | None = None) -> list[Path]:
    """Detect every sequence of a dataset folder into ``out_dir/<sequence_id>.npz``
    (:mod:`fast3d.data.boxes_io`, sensor frame). Sequences already written are skipped unless
    ``overwrite`` (files are atomic, so a killed run resumes). ``progress(sid, frames)`` is called
    after each sequence. Returns the files of all requested sequences.

    ``out_dir/detect.json`` records what the files were detected with (:func:`detection_record`:
    ``settings``, e.g. the model's identity, and the TTA settings). Resuming into a folder written
    with other settings, or by a version that wrote no record, is refused unless ``overwrite``;
    then the old files are removed before the new record is written, so a killed overwrite
    resumes without mixing two detectors' output (:func:`check_detection_folder`)."""
    from ..artifacts import atomic_write_json
    from ..data import open_dataset
    from ..data.boxes_io import write_sequence_boxes

    out_dir = Path(out_dir)
    ds = open_dataset(data)
    ids = ds.sequence_ids() if sequences is None else list(sequences)
    record = detection_record(tta, settings)
    for old in check_detection_folder(out_dir, ids, record, overwrite):
        old.unlink()
    atomic_write_json(out_dir / SETTINGS_FILE, record)
    paths = []
    for sid in ids:
        path = out_dir / f"{sid}.npz"
        if path.is_file() and not overwrite:
            paths.append(path)
            continue
        seq = ds.sequence(sid)
        per_frame = detect_sequence(detector, iter(seq), tta=tta, batch_size=batch_size)
        paths.append(write_sequence_boxes(path, sid, per_frame))
        if progress is not None:
            progress(sid, len(per_frame))
    return paths
