"""Built-in LiDAR 3-D detectors and test-time augmentation (Sec. 3.1).

FAST3D works with any vanilla detector and never changes it. This package provides two that train
on a CPU in minutes and on a GPU with the same code, sharing a PointPillars-style pillar encoder
and 2-D BEV backbone:

- ``head="center"``: anchor-free CenterPoint-style heatmaps (:mod:`.center_head`);
- ``head="anchor"``: PointPillars/SECOND-style per-class anchors at the source mean sizes
  (:mod:`.anchor_head`);

plus training (:func:`train_detector`), inference (:func:`load_detector`), score calibration on
labelled source frames (:func:`calibrate_run`, so that Sec. 3.1's 0.8 means what it says), three-scale test-time
augmentation (:func:`detect_tta`) and the :class:`Detector` interface other detectors stand behind
(:class:`PrecomputedDetector` for detection files).
"""

from .calibration import CalibrationConfig, ScoreCalibration, fit_calibration, load_calibration
from .config import (PRESETS, AugmentConfig, DetectorConfig, GridConfig, TrainConfig,
                     load_config, save_config, with_head, with_view)
from .infer import BuiltinDetector, calibrate_run, load_detector
from .interface import Detector, PrecomputedDetector
from .samples import DatasetSamples
from .train import train_detector
from .tta import TTAConfig, detect_tta, merge_passes, tta_passes

__all__ = ["CalibrationConfig", "ScoreCalibration", "fit_calibration", "load_calibration",
           "calibrate_run", "PRESETS", "AugmentConfig", "DetectorConfig", "GridConfig", "TrainConfig",
           "load_config", "save_config", "with_head", "with_view", "BuiltinDetector", "load_detector",
           "Detector", "PrecomputedDetector", "DatasetSamples", "train_detector", "TTAConfig",
           "detect_tta", "merge_passes", "train_from_folder", "tta_passes"]


def train_from_folder(data, cfg, out_dir, labels=None, device="auto", resume=True, progress=True):
    """:func:`train_detector` on :class:`DatasetSamples` of ``data`` (and optional ``labels``)."""
    return train_detector(DatasetSamples(data, labels), cfg, out_dir, device=device,
                          resume=resume, progress=progress)
