"""Pseudo-labels of one sequence, every stage kept (FAST3D, Sec. 3.1-3.3).

``raw`` detections (sensor frame) -> ``thresholded`` (confidence >= 0.8, inside the +-60 deg
pseudo-labelling field of view) -> world frame -> flow-aware tracking -> refinement stages ->
back to the sensor frame. :func:`generate_pseudo_labels` is a pure function of records.

==============  ===========================================================================
stage           content (per frame, sensor frame)
==============  ===========================================================================
``raw``         the detections as given
``thresholded`` confidence >= :attr:`PseudoLabelConfig.score_threshold`, inside the FOV
``tracked``     boxes of the flow-aware tracker (Sec. 3.2), after its class check
                (:mod:`fast3d.tracking.classes`: walking "cyclists" tracked as pedestrians)
``filtered``    after track filtering (Sec. 3.3)
``corrected``   after size / static correction (Sec. 3.3)
``recovered``   plus tracks recovered by flow consistency (Sec. 3.3)
``completed``   plus backward completion (Sec. 3.3); the final pseudo-labels
==============  ===========================================================================
"""

from __future__ import annotations

import copy
from dataclasses import dataclass


from ..errors import ConfigError, Fast3DError
from ..geometry import transform_boxes
from ..records import Boxes, Flow, Frame
from ..refinement import STAGES, RefinementConfig, refine
from ..tracking import TrackerConfig, TrackSet, track_with_class_check
from ..tracking.motion import in_fov

#: every stage :func:`generate_pseudo_labels` returns, in pipeline order
ALL_STAGES: tuple[str, ...] = ("raw", "thresholded") + STAGES
#: the stage used as the final pseudo-labels
FINAL_STAGE = "completed"


#: settings added to :class:`PseudoLabelConfig` after configs were saved (key path) -> the value the
#: code before them behaved as: a saved config lacking them still resumes (:func:`with_implied`)
IMPLIED: dict[tuple[str, ...], object] = {("refinement", "smooth_window"): 0.0,
                                          ("refinement", "smooth_min_detections"): 3,
                                          ("refinement", "square_classes"): [],
                                          ("refinement", "duplicate_inside"): None,
                                          ("refinement", "footprint_all_classes"): []}


def with_implied(saved: dict) -> dict | None:
    """A saved :class:`PseudoLabelConfig` (as a dict) with the settings added since filled in
    (:data:`IMPLIED`); ``None`` where its layout is not a config's."""
    if not isinstance(saved, dict):
        return None
    out = copy.deepcopy(saved)
    for path, value in IMPLIED.items():
        d = out
        for key in path[:-1]:
            d = d.get(key)
            if not isinstance(d, dict):
                return None
        d.setdefault(path[-1], value)
    return out


@dataclass(frozen=True)
class PseudoLabelConfig:
    """Pseudo-label generation: thresholding, tracking and refinement settings."""

    score_threshold: float = 0.8
    """Detections with confidence >= this start the pipeline (Sec. 3.1)."""
    fov_deg: float | None = 60.0
    """Degrees, half-angle of the pseudo-labelling field of view about the sensor's +x axis
    (Sec. 4.1 widens KITTI's ~45 deg to 60 deg). ``None``: 360 deg. Also sets the tracker's."""
    tracker: TrackerConfig = TrackerConfig()
    """Flow-aware tracker settings (Sec. 3.2); its ``fov_deg`` is replaced by :attr:`fov_deg`."""
    refinement: RefinementConfig = RefinementConfig()
    """Refinement settings (Sec. 3.3); its ``motion`` is replaced by the resolved tracker config."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ConfigError(f"PseudoLabelConfig.score_threshold must be in [0, 1], "
                              f"got {self.score_threshold}")

    def resolved(self) -> tuple[TrackerConfig, RefinementConfig]:
        """The tracker and refinement configs with the shared FOV and motion settings applied."""
        from dataclasses import replace
        tr = replace(self.tracker, fov_deg=self.fov_deg)
        return tr, replace(self.refinement, motion=tr)


def threshold_detections(frames: list[Frame], detections: list[Boxes],
                         cfg: PseudoLabelConfig) -> list[Boxes]:
    """Keep detections with score >= threshold whose centre is inside the FOV (sensor frame)."""
    out = []
    for f, d in zip(frames, detections):
        if d.frame != "sensor":
            raise Fast3DError(f"detections of frame {f.frame_id} are in the {d.frame} frame, "
                             "expected sensor")
        keep = (d.scores >= cfg.score_threshold) & in_fov(d.boxes, cfg.fov_deg)
        out.append(d.select(keep))
    return out


def to_world(frames: list[Frame], boxes: list[Boxes]) -> list[Boxes]:
    """Sensor-frame boxes -> world frame, per frame."""
    return [b.with_(boxes=transform_boxes(b.boxes, f.pose), frame="world")
            for f, b in zip(frames, boxes)]


def generate_tracks(frames: list[Frame], detections_sensor: list[Boxes], flows: list[Flow | None],
                    cfg: PseudoLabelConfig = PseudoLabelConfig()):
    """Thresholded detections (sensor frame) and every track stage (world frame) of a sequence."""
    if len(detections_sensor) != len(frames):
        raise Fast3DError(f"{len(detections_sensor)} detection sets for {len(frames)} frames")
    tr_cfg, ref_cfg = cfg.resolved()
    thr = threshold_detections(frames, detections_sensor, cfg)
    tracks, _ = track_with_class_check(frames, to_world(frames, thr), flows, tr_cfg)
    return thr, refine(tracks, frames, flows, ref_cfg)


def generate_pseudo_labels(frames: list[Frame], detections_sensor: list[Boxes],
                           flows: list[Flow | None],
                           cfg: PseudoLabelConfig = PseudoLabelConfig()) -> dict[str, list[Boxes]]:
    """Pseudo-labels of one sequence at every stage.

    Args:
        frames: the sequence (points sensor frame, sensor -> world poses).
        detections_sensor: per frame, the detector's boxes in the sensor frame, with scores.
        flows: per frame, world-frame flow of its points towards the next frame (or ``None``).
        cfg: configuration.
    Returns:
        stage (:data:`ALL_STAGES`) -> per-frame :class:`Boxes` in the sensor frame; tracker
        stages carry ``track_ids`` and track confidences as ``scores``.
    """
    thr, stages = generate_tracks(frames, detections_sensor, flows, cfg)
    out = {"raw": list(detections_sensor), "thresholded": thr}
    out.update(stages_to_sensor(frames, stages))
    return out


def stages_to_sensor(frames: list[Frame], stages: dict[str, TrackSet]) -> dict[str, list[Boxes]]:
    """Track stages (world) -> per-frame sensor-frame boxes."""
    poses = [f.pose for f in frames]
    return {name: ts.to_boxes(poses) for name, ts in stages.items()}


def count_boxes(per_frame: list[Boxes]) -> int:
    return int(sum(len(b) for b in per_frame))


def stage_counts(labels: dict[str, list[Boxes]]) -> dict[str, int]:
    """Boxes per stage."""
    return {k: count_boxes(v) for k, v in labels.items()}


__all__ = ["PseudoLabelConfig", "ALL_STAGES", "FINAL_STAGE", "generate_pseudo_labels",
           "generate_tracks", "threshold_detections", "to_world", "stages_to_sensor",
           "stage_counts"]
