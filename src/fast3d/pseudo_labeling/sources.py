"""Where a sequence's detections and flow come from (inputs of the pseudo-label pipeline).

Detections (``DetectionSource``, sensor frame, one ``list[Boxes]`` per sequence):

- ``fast3d``: a folder of ``<sequence_id>.npz`` files in the project format
  (:mod:`fast3d.data.boxes_io`);
- ``ab3dmot``: AB3DMOT's KITTI-tracking detection files (``<sequence_id>.txt`` in the folder or in
  per-class sub-folders), converted with the KITTI tracking dataset's calibration;
- ``model``: the built-in detector of a training run (:func:`fast3d.detection.load_detector`)
  with three-scale test-time augmentation (Sec. 3.1), all scores kept (thresholding is the
  pipeline's next stage); ``tta_vertical`` / ``tta_horizontal_classes`` / ``tta_merge`` choose
  the scaling and the merge as :class:`fast3d.detection.TTAConfig`'s fields of those names (not
  in the paper).

Flow (``flow_source``): ``"gt"`` (the dataset's ground-truth flow, e.g. the simulator's), an
estimator name of :data:`fast3d.flow.interface.ESTIMATORS` (``"icp"``, ``"nn"``, ``"zero"``), or a
flow folder written by ``fast3d flow`` (read with ``fast3d.flow.open_flow_folder``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..data.api import Sequence
from ..data.boxes_io import read_sequence_boxes
from ..errors import ConfigError, DataError
from ..records import Boxes, Flow, Frame, check_class_names

DETECTION_FORMATS = ("fast3d", "ab3dmot", "model")


@dataclass(frozen=True)
class DetectionSource:
    """Detections of every sequence: a folder (``fast3d`` / ``ab3dmot``) or a model run dir."""

    path: str
    format: str = "fast3d"
    device: str = "cpu"
    tta_vertical: bool = True
    """``model``: TTA scales the points' height too (the paper's uniform scaling)"""
    tta_horizontal_classes: tuple[str, ...] = ()
    """``model``: classes whose TTA boxes come from the cloud scaled in x and y only"""
    tta_merge: str = "nms"
    """``model``: how the scales' boxes merge (:attr:`fast3d.detection.TTAConfig.merge`)"""
    tta_min_score: float = 0.8
    """``model``, ``tightest`` merge: the confidence a box needs to be chosen, the
    pseudo-labels' threshold (:attr:`fast3d.detection.TTAConfig.tight_min_score`)"""

    def __post_init__(self) -> None:
        if self.format not in DETECTION_FORMATS:
            raise ConfigError(f"detection format must be one of {DETECTION_FORMATS}, got {self.format!r}")
        if self.format != "model" and (not self.tta_vertical or self.tta_horizontal_classes
                                       or self.tta_merge != "nms"):
            raise ConfigError("TTA settings apply to detections of a model only")
        check_class_names(self.tta_horizontal_classes, "TTA horizontal classes")
        if self.tta_merge not in ("nms", "tightest"):
            raise ConfigError(f"TTA merge must be 'nms' or 'tightest', got {self.tta_merge!r}")
        if not Path(self.path).exists():
            raise DataError(self.path, "detections folder / model run does not exist")

    def load(self, sequence: Sequence, frames: list[Frame], dataset=None) -> list[Boxes]:
        """Per-frame sensor-frame detections of ``sequence``."""
        sid = sequence.sequence_id
        if self.format == "fast3d":
            path = Path(self.path) / f"{sid}.npz"
            if not path.exists():
                raise DataError(path, f"no detections for sequence {sid}")
            _, dets = read_sequence_boxes(path)
        elif self.format == "ab3dmot":
            dets = self._ab3dmot(sid, len(frames), dataset)
        else:
            dets = self._model(frames)
        if len(dets) < len(frames):  # files end at the last frame with a detection
            dets = list(dets) + [Boxes.empty() for _ in range(len(frames) - len(dets))]
        if len(dets) != len(frames):
            raise DataError(self.path, f"sequence {sid}: detections for {len(dets)} frames, "
                                       f"the sequence has {len(frames)}")
        return [d if len(d) else Boxes.empty() for d in dets]

    def _ab3dmot(self, sid: str, n: int, dataset) -> list[Boxes]:
        from ..data.detections import read_ab3dmot_detections
        from ..data.kitti_calib import read_calib
        root = Path(self.path)
        files = sorted(root.glob(f"{sid}.txt")) + sorted(root.glob(f"*/{sid}.txt"))
        if not files:
            raise DataError(root, f"no AB3DMOT detection file {sid}.txt (or */{sid}.txt)")
        ddir = getattr(dataset, "dir", None)
        if ddir is None:
            raise DataError(root, "AB3DMOT detections need a KITTI tracking dataset (calibration)")
        calib = read_calib(Path(ddir) / "calib" / f"{sid}.txt")
        return read_ab3dmot_detections(files, calib, num_frames=n)

    def _model(self, frames: list[Frame]) -> list[Boxes]:
        from ..detection import TTAConfig, detect_tta, load_detector
        det = _DETECTORS.get(self.path)
        if det is None:
            import multiprocessing
            import torch
            if multiprocessing.parent_process() is not None:  # a pool worker: one core each
                torch.set_num_threads(1)
            det = _DETECTORS[self.path] = load_detector(self.path, device=self.device)
        return detect_tta(det, frames, TTAConfig(score_threshold=0.0, vertical=self.tta_vertical,
                                                 horizontal_classes=tuple(self.tta_horizontal_classes),
                                                 merge=self.tta_merge,
                                                 tight_min_score=self.tta_min_score))


_DETECTORS: dict = {}  # one loaded detector per worker process


FLOW_SOURCES_DOC = "gt | icp | nn | zero | <flow folder>"


def load_flows(flow_source: str, sequence: Sequence, frames: list[Frame]) -> list[Flow | None]:
    """Flow of every frame towards the next (``None`` for the last frame)."""
    n = len(frames)
    if flow_source == "gt":
        if not sequence.has_flow:
            raise DataError(None, f"sequence {sequence.sequence_id} has no ground-truth flow; "
                                  "use an estimator (icp, nn, zero) or a flow folder")
        return [sequence.flow(i) for i in range(n - 1)] + [None]
    from ..flow.interface import ESTIMATORS, make_estimator
    if flow_source in ESTIMATORS:
        est = make_estimator(flow_source)
        return [est.estimate(frames[i], frames[i + 1]) for i in range(n - 1)] + [None]
    folder = Path(flow_source)
    if not folder.is_dir():
        raise ConfigError(f"flow source must be {FLOW_SOURCES_DOC}; {flow_source!r} is none of these")
    from ..flow.io import open_flow_folder  # written by ``fast3d flow``
    flows = open_flow_folder(folder)
    sid = sequence.sequence_id
    out = [flows.read(sid, i) for i in range(n)]
    if n > 1 and all(f is None for f in out[:-1]):
        raise DataError(folder, f"no flow files for sequence {sid}")
    for i, f in enumerate(out):
        if f is not None and len(f) != len(frames[i].points):
            raise DataError(flows.path(sid, i), f"{len(f)} flow vectors for "
                                                f"{len(frames[i].points)} points of frame {i}")
    return out
