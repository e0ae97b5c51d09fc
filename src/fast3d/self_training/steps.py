"""The work inside the main job's stages: detect, flow, pseudo-label, train (Sec. 3.1-3.4).

Each function does one step over a split of sequences, writing per-sequence files atomically so
that a stage killed half-way skips the sequences it had finished when it runs again. The
pseudo-label step (:func:`pseudo_labels`) is a pure function of records; the others call the
detection, flow and pseudo-labelling packages and write files.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

from ..baselines import KalmanTrackerConfig, naive_pseudo_labels, track_kalman
from ..errors import Fast3DError
from ..records import Boxes, Flow, Frame
from .artifacts import read_box_folder, seq_file, write_box_folder
from .config import MethodConfig

Progress = Callable[[str, int], object]  # (description, total) -> tqdm-like bar


def frames_of(seq) -> list[Frame]:
    """All frames of a :class:`~fast3d.data.api.Sequence`, in order."""
    return [seq.frame(i) for i in range(len(seq))]


def _bar(desc: str, total: int, enabled: bool):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="seq", leave=False, disable=not enabled)


# ----------------------------------------------------------------------------- detection
def _detect_each(sequences, out_dir: Path, desc: str, detect: Callable[[list[Frame]], list[Boxes]],
                 progress: bool) -> dict:
    """``detect(frames)`` of every sequence into ``out_dir``; sequences already written are kept."""
    boxes = 0
    with _bar(desc, len(sequences), progress) as bar:
        for seq in sequences:
            path = seq_file(out_dir, seq.sequence_id)
            if path.is_file():
                boxes += sum(len(b) for b in read_box_folder(out_dir, [seq.sequence_id])[0])
            else:
                dets = detect(frames_of(seq))
                write_box_folder(out_dir, seq.sequence_id, dets)
                boxes += sum(len(b) for b in dets)
            bar.update(1)
    return {"sequences": len(sequences), "boxes": int(boxes)}


def detect_split(detector, sequences, out_dir: Path, tta, progress: bool = True) -> dict:
    """Detections of every sequence into ``out_dir`` (``tta``: a ``TTAConfig`` or ``None``)."""
    from ..detection import detect_tta
    return _detect_each(sequences, out_dir, f"detect {out_dir.parent.name}/{out_dir.name}",
                        lambda frames: detect_tta(detector, frames, tta) if tta is not None
                        else detector.detect(frames), progress)


def pass_split(detector, sequences, out_dir: Path, scale: float, vertical: bool,
               progress: bool = True) -> dict:
    """One test-time pass (:func:`fast3d.detection.tta.tta_passes`) of every sequence into
    ``out_dir``: all of the detector's boxes on the cloud scaled by ``scale``, in original scale."""
    from ..detection.tta import detect_scaled
    return _detect_each(sequences, out_dir, f"detect {out_dir.parent.name}",
                        lambda frames: detect_scaled(detector, frames, scale, vertical), progress)


def merge_split(pass_dirs: list[Path], sequences, out_dir: Path, tta) -> dict:
    """The TTA detections of ``tta`` from its passes' folders (``pass_dirs[k]``: pass ``k`` of
    :func:`fast3d.detection.tta.tta_passes`), every sequence into ``out_dir``: the same boxes as
    :func:`detect_split` with ``tta`` (the ``tightest`` merge reads the sequences' points)."""
    from ..detection.tta import merge_passes
    boxes = 0
    for seq in sequences:
        sid = seq.sequence_id
        per_pass = [read_box_folder(d, [sid])[0] for d in pass_dirs]
        merged = merge_passes(per_pass, tta, frames_of(seq) if tta.merge == "tightest" else None)
        write_box_folder(out_dir, sid, merged)
        boxes += sum(len(b) for b in merged)
    return {"sequences": len(sequences), "boxes": int(boxes)}


def self_calibrate(model_dir: Path, raw_dir: Path, label_dir: Path, sequence_ids: list[str],
                   out_dir: Path) -> dict:
    """Refit a re-trained model's score calibration on the pseudo-labels it was trained on.

    Not in the paper (whose detectors are calibrated enough for its 0.8): a re-trained model
    inherits the source model's Platt scaling (:func:`train`), fitted on labelled source frames,
    but its raw scores have moved; measured (``benchmarks/results/run.md``) the inherited map
    kept too few boxes (quick preset: 44 in cycle 2). This refit counts a detection as a hit when
    it matches one of the model's own training pseudo-labels (loose 3-D IoU, the pseudo-labelling
    field of view), so it needs no target labels and no source data. A class with too few hits
    keeps the inherited map. Writes ``<model_dir>/calibration.json`` and the calibrated
    detections of ``raw_dir`` into ``out_dir``.
    """
    from ..detection.calibration import load_calibration, save_calibration
    from ..detection.checkpoint import read_run_config
    raw = read_box_folder(raw_dir, sequence_ids)
    labels = read_box_folder(label_dir, sequence_ids)
    fov = read_run_config(model_dir).detector.grid.detect_fov_deg
    cal, refit = refit_calibration([b for seq in raw for b in seq], [b for seq in labels for b in seq],
                                   load_calibration(model_dir), fov)
    save_calibration(cal, model_dir)
    for sid, seq in zip(sequence_ids, raw):
        write_box_folder(out_dir, sid, [cal.apply_boxes(b) for b in seq])
    return {"refit": refit, "inherited": sorted(set(cal.params) - set(refit)),
            "params": {k: list(v) for k, v in cal.params.items()},
            "counts": {k: list(v) for k, v in cal.counts.items()}}


def refit_calibration(raw: list[Boxes], labels: list[Boxes], inherited, fov_deg: float):
    """The pure core of :func:`self_calibrate`: Platt scaling of raw-score detections ``raw``
    fitted against pseudo-labels ``labels`` (same frames), classes without a fit keeping
    ``inherited``'s map (a :class:`~fast3d.detection.calibration.ScoreCalibration` or ``None``).
    Returns ``(calibration, classes refitted)``."""
    from ..detection.calibration import CalibrationConfig, ScoreCalibration, fit_calibration
    cfg = CalibrationConfig(fov_deg=fov_deg)
    fit = fit_calibration(raw, labels, cfg)
    params = {**(inherited.params if inherited else {}), **fit.params}
    return ScoreCalibration(params, fit.counts, cfg), sorted(fit.params)


# ----------------------------------------------------------------------------- flow
def flow_split(estimator, sequences, out_dir: Path, progress: bool = True,
               name: str | None = None, workers: int = 1) -> dict:
    """Forward scene flow of every frame towards the next, written as a flow folder
    (:mod:`fast3d.flow.io`: the format ``fast3d flow`` writes and ``fast3d pseudo-label --flow``
    reads) by ``workers`` processes (:func:`fast3d.flow.interface.write_flows`: the same files
    as one); frames already written are skipped, so a killed stage resumes."""
    from tqdm import tqdm

    from ..flow.interface import write_flows
    from ..flow.io import open_flow_folder, write_config
    folder = open_flow_folder(out_dir)
    if name is not None:
        write_config(folder.root, {"estimator": name})
    jobs = [(seq, "forward", [i for i in range(len(seq) - 1) if not folder.has(seq.sequence_id, i)])
            for seq in sequences]
    with tqdm(total=sum(len(j[2]) for j in jobs), desc=f"flow {Path(out_dir).name}", unit="frame",
              leave=False, disable=not progress) as bar:
        write_flows(folder, jobs, estimator, workers, bar.update)
    return {"sequences": len(sequences), "frames": sum(len(seq) for seq in sequences)}


def read_split_flows(out_dir: Path, seq, frames: list[Frame]) -> list[Flow | None]:
    """The flows :func:`flow_split` wrote for ``seq`` (``None`` for the last frame), checked
    against its frames (one-line :class:`~fast3d.errors.DataError` otherwise)."""
    from ..pseudo_labeling.sources import load_flows
    return load_flows(str(out_dir), seq, frames)


# ----------------------------------------------------------------------------- pseudo-labels
def final_stage(method: MethodConfig, label_stage: str = "completed") -> str:
    """The pseudo-label stage a method trains on (``label_stage`` unless it is naive)."""
    return "thresholded" if method.labels == "naive" else label_stage


def _ablate(stages: dict, frames, flows, method: MethodConfig, ref_cfg) -> dict:
    """Drop recovery and/or backward completion from the refinement's stages (Sec. 3.3)."""
    from ..refinement import backward_complete
    stages = dict(stages)
    if not method.recovery:
        stages["recovered"] = stages["corrected"]
        stages["completed"] = (backward_complete(stages["corrected"], frames, flows, ref_cfg)
                               if method.backward_completion else stages["corrected"])
    elif not method.backward_completion:
        stages["completed"] = stages["recovered"]
    return stages


def pseudo_labels(frames: list[Frame], detections: list[Boxes], flows: list[Flow | None],
                  method: MethodConfig, pl_cfg=None,
                  kalman_cfg: KalmanTrackerConfig | None = None) -> dict[str, list[Boxes]]:
    """Pseudo-labels of one sequence at every stage, per the method (sensor frame).

    ``fast3d``: flow-aware tracker + refinement (:func:`fast3d.pseudo_labeling.generate_tracks`);
    ``kalman``: the Kalman tracker's tracks through the same refinement; ``naive``: thresholded
    detections only. Ablations drop recovery / backward completion; the method's own
    smoothing window (:attr:`MethodConfig.smooth_window`) replaces the run's.
    """
    from ..pseudo_labeling.pipeline import PseudoLabelConfig
    from ..pseudo_labeling.pipeline import (generate_tracks, stages_to_sensor,
                                            threshold_detections, to_world)
    from ..refinement import refine
    pl_cfg = method.pseudo_label_config(pl_cfg or PseudoLabelConfig())
    tr_cfg, ref_cfg = pl_cfg.resolved()
    if method.labels == "naive":
        thr = threshold_detections(frames, detections, pl_cfg)
        return {"raw": list(detections), "thresholded": naive_pseudo_labels(thr, pl_cfg.score_threshold)}
    if method.labels == "fast3d":
        thr, stages = generate_tracks(frames, detections, flows, pl_cfg)
    elif method.labels == "kalman":
        thr = threshold_detections(frames, detections, pl_cfg)
        kt = track_kalman(to_world(frames, thr), [f.timestamp for f in frames], kalman_cfg)
        stages = refine(kt.to_trackset(frames, flows, tr_cfg.termination_upper_fraction), frames, flows, ref_cfg)
    else:  # pragma: no cover - guarded by the config's Literal
        raise Fast3DError(f"unknown label source {method.labels!r}")
    stages = _ablate(stages, frames, flows, method, ref_cfg)
    return {"raw": list(detections), "thresholded": thr, **stages_to_sensor(frames, stages)}


# ----------------------------------------------------------------------------- training
def train(samples: Iterator[tuple[Frame, Boxes]], cfg, out_dir: Path,
          device: str, init_from: Path | None = None, progress: bool = True) -> Path:
    """Train (or re-train from ``init_from``) a built-in detector into ``out_dir``."""
    from ..detection import train_detector
    out = Path(train_detector(samples, cfg, out_dir, device=device, resume=True,
                              progress=progress, init_from=init_from))
    if init_from is not None:
        # the re-trained model keeps its source model's score calibration: it was fitted on
        # labelled source frames, and neither target labels nor source data may be used now
        from ..detection.calibration import FILE
        src = Path(init_from) / FILE
        if src.is_file() and not (out / FILE).is_file():
            from ..artifacts import atomic_write_bytes
            atomic_write_bytes(out / FILE, src.read_bytes())
    return out


def retrain_config(model_dir: Path, epochs: int, lr: float, seed: int,
                   refit_size_prior: bool = False, refit_anchors: bool = False):
    """The source model's resolved config with the self-training schedule (Sec. 4.1): the
    detector itself is left exactly as it was; with ``refit_size_prior`` the center head's
    per-class size prior is cleared, so that the training resolves it from the pseudo-labels' class means
    (:attr:`~fast3d.self_training.config.SelfTrainingConfig.refit_size_prior`). The whole
    detector re-trains (Sec. 3.4), also where the source model's second stage was added with
    a frozen first stage (``TrainConfig.frozen``), for the paper's ``epochs`` alone: the
    source training's extra epochs of the second stage alone (``refiner_epochs``) are for a
    second stage that starts from nothing, and a cycle starts from a trained one. With
    ``refit_anchors`` the anchor head's anchor sizes are cleared the same way (not in the
    paper): they become the pseudo-labels' class means, which also rescales the sizes and
    centre offsets its weights decode."""
    from ..detection.checkpoint import read_run_config
    cfg = replace(read_run_config(model_dir), epochs=epochs, lr=lr, seed=seed, frozen=(),
                  refiner_epochs=0)
    if refit_anchors and cfg.detector.head == "anchor":
        cfg = replace(cfg, detector=replace(cfg.detector, anchor_sizes=None))
    if refit_size_prior and cfg.detector.head == "center":
        # (the anchor head's centre and height offsets are in units of its anchor sizes, so a
        # refit would move the boxes its weights decode; not measured, left as it was)
        cfg = replace(cfg, detector=replace(cfg.detector, anchor_sizes=None))
    return cfg
