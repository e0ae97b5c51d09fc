"""Configuration of the flow-aware tracker (FAST3D, Sec. 3.2).

Every number of the paper is a field here with the paper's value as default and the section it
comes from; choices the paper leaves open are marked "(not in the paper)" and say why.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..errors import ConfigError


@dataclass(frozen=True)
class TrackerConfig:
    """Flow-aware tracking-by-detection in the world frame (Sec. 3.2)."""

    association_iou: Literal["bev", "3d"] = "bev"
    """IoU used for the Hungarian assignment of detections to predicted tracks (Sec. 3.2 says
    "intersection over union" without the kind). BEV is chosen: cross-domain detectors are
    least reliable in z and height, and a z offset should not break an otherwise good match."""

    min_iou: float = 0.0
    """An assigned pair must have IoU strictly above this (unitless); 0 means "any overlap"."""

    class_aware: bool = True
    """Only associate detections with tracks of the same class (not in the paper; a vehicle
    detection updating a pedestrian track is never wanted)."""

    max_heading_change_deg: float = 30.0
    """Degrees. The track heading is updated by a detection only if it differs by less than
    this; otherwise the previous heading is kept (Sec. 3.2)."""

    max_velocity_change: float = 1.5
    """m/s. Flow outlier gate: a new mean-flow velocity whose speed differs from the previous
    estimate by more than this is rejected and the previous estimate kept (Sec. 3.2)."""

    max_flow_direction_change_deg: float = 30.0
    """Degrees. Flow outlier gate on the direction of motion: a change of more than this is an
    outlier and the previous estimate is kept (Sec. 3.2). Only tested when both the old and the
    new speed exceed :attr:`moving_speed`, since the direction of a near-zero vector is noise."""

    confirm_motion_change: bool = True
    """Not in the paper. A standing track (at most :attr:`moving_speed`) whose velocity estimate
    the outlier gate rejected takes it when the next frame's estimate agrees with it (passes the
    same gate against it): two consecutive agreeing estimates are motion, not an outlier
    (:func:`~fast3d.tracking.motion.confirm_velocity`). The paper's gate compares with the
    track's current velocity only, so a track whose first estimate is zero, where the flow
    estimator missed the object in its first frame, rejects every later one and never moves.
    Measured (session 13, ICP flow, benchmarks/results/pseudo_labels.md): on the 12 x 40
    waymo-like frames of the benchmark run 28 % of the tracked boxes on moving vehicles had less
    than half the true speed, 71 % of them where the flow of the object's own points was right,
    and lagged 0.74 m along the heading (median); final Vehicle labels at IoU 0.7 75.3 -> 78.5 %
    precision, 62.9 -> 66.3 % recall, pedestrians and cyclists unchanged. Confirming changes of
    moving tracks too lost 1.3 points of pedestrian recall on the issue-8 benchmark.
    ``False``: the paper's gate alone."""
    moving_speed: float = 0.8
    """m/s. Tracks faster than this are *moving*: they end when no points remain in their box;
    slower (static) tracks live while inside the field of view (Sec. 3.2)."""

    fov_deg: float | None = 60.0
    """Degrees, half-angle of the horizontal field of view about the sensor's +x axis. Tracks
    whose centre leaves it end. The paper widens KITTI's ~45 deg to 60 deg for pseudo-labelling
    (Sec. 4.1). ``None``: 360 deg."""

    max_range: float | None = None
    """Metres (sensor frame, BEV). Tracks beyond it end; ``None``: no limit (not in the paper)."""

    flow_upper_fraction: float = 1.0
    """Fraction (0, 1] of a box's height, from the top, whose points give the track's mean flow.
    1.0 = all points inside the box, as in Sec. 3.2."""

    termination_upper_fraction: float = 0.7
    """Fraction (0, 1] of a box's height, from the top, whose points keep a moving track alive;
    points flagged ``Flow.is_ground`` never count. Sec. 3.2 says "no more points within their
    bounding box"; ground points inside the box bottom would keep every track alive, so the
    upper-70 % rule of backward completion (Sec. 3.3) is reused here."""

    ignore_ground_flow: bool = True
    """Skip points flagged ``Flow.is_ground`` when averaging flow (the paper removes ground points
    with RANSAC before estimating flow, Sec. 4.1)."""

    default_dt: float = 0.1
    """Seconds between frames when neither timestamps nor flow give it (10 Hz LiDAR, Sec. 3.3)."""

    walking_cyclists: bool = True
    """Relabel as pedestrians the cyclist tracks that move at walking pace (the larger of their
    median flow speed and their detections' mean speed lies between :attr:`moving_speed` and
    :attr:`walking_speed`) and track again (:mod:`fast3d.tracking.classes`; not in the paper).
    A source detector calls dense, near pedestrians of the target domain cyclists: with the
    session-6 KITTI-like model on the benchmark's waymo-like sequences (seed 7, 4 x 100 frames)
    229 of 386 thresholded cyclist detections lay on pedestrians, whose tracks walked at 1.0-1.6
    m/s; the simulated cyclists ride at 3-7 m/s. Final labels (benchmarks/results/
    pseudo_labels.md, session 7), GT flow: cyclist P / R at IoU 0.5 31.8 / 78.7 -> 94.4 / 78.7 %
    and recovery's cyclist precision cost -10.5 -> 0.0 points, pedestrian recall gain +12.3 ->
    +15.7 points; ICP flow: cyclist precision 9.1 -> 100 % at 34 % recall, pedestrian +1.5 ->
    +6.3. Tuning seeds 11 / 12: pedestrian recall gain +11.2 -> +14.0 / +18.0 -> +23.7 points,
    seed 12's cyclist precision 8.3 -> 100 % at equal recall. ``False``: one tracking pass, the
    detector's classes."""
    walking_speed: float = 2.5
    """m/s, the fastest track speed :attr:`walking_cyclists` takes for a walking pedestrian
    (walking is about 1.4 m/s; cycling 3-7 m/s)."""
    walking_min_rows: int = 5
    """Only tracks with at least this many boxes are judged (the length filter's 0.5 s at
    10 Hz, Sec. 3.3): a median speed over fewer frames is noise."""
    walking_overlap_iou: float = 0.1
    """A relabelled detection overlapping (BEV IoU above this) a pedestrian detection of the same
    frame is dropped: the detector's per-class NMS keeps a pedestrian and a cyclist box of one
    object side by side, and two pedestrian boxes would start two tracks."""
    pedestrian_size: tuple[float, float, float] = (0.8, 0.6, 1.73)
    """``(l, w, h)`` m a relabelled detection takes when the sequence has no pedestrian
    detection to take the median size from (the KITTI pedestrian mean)."""

    def __post_init__(self) -> None:
        if self.association_iou not in ("bev", "3d"):
            raise ConfigError(f"TrackerConfig.association_iou must be 'bev' or '3d', "
                              f"got {self.association_iou!r}")
        if not 0.0 <= self.min_iou < 1.0:
            raise ConfigError(f"TrackerConfig.min_iou must be in [0, 1), got {self.min_iou}")
        for name in ("max_heading_change_deg", "max_velocity_change",
                     "max_flow_direction_change_deg", "moving_speed", "default_dt"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"TrackerConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.fov_deg is not None and not 0 < self.fov_deg <= 180:
            raise ConfigError(f"TrackerConfig.fov_deg must be in (0, 180] or None, got {self.fov_deg}")
        if self.walking_cyclists and not self.walking_speed > self.moving_speed:
            raise ConfigError(f"TrackerConfig.walking_speed must exceed moving_speed "
                              f"({self.moving_speed}), got {self.walking_speed}")
        if not self.walking_min_rows >= 1 or not all(v > 0 for v in self.pedestrian_size):
            raise ConfigError("TrackerConfig.walking_min_rows must be >= 1 and pedestrian_size "
                              f"positive, got {self.walking_min_rows}, {self.pedestrian_size}")
        if not 0 < self.termination_upper_fraction <= 1:
            raise ConfigError("TrackerConfig.termination_upper_fraction must be in (0, 1], "
                              f"got {self.termination_upper_fraction}")
        if not 0 < self.flow_upper_fraction <= 1:
            raise ConfigError("TrackerConfig.flow_upper_fraction must be in (0, 1], "
                              f"got {self.flow_upper_fraction}")
