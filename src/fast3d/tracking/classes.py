"""A class check between two tracking passes: walking "cyclists" are pedestrians (not in FAST3D).

A detector trained in one domain confuses classes in another: the KITTI-like source model calls
the dense, near pedestrians of the Waymo-like target cyclists. The tracker is class-aware, so
such a pedestrian leaves a cyclist track that false labels follow, and its pedestrian labels
go missing. The flow-aware tracker measures each track's speed, which the detector cannot.
A "cyclist" whose track moves at walking pace (:attr:`TrackerConfig.walking_speed`) is taken for
a pedestrian; the speed is its median flow speed, or its detections' mean speed where that is
higher. Its detections are relabelled and given the median pedestrian size of the sequence's
detections (the size of this domain's pedestrians as the detector sees them; their bottom stays
where it was). They are dropped where the detector reported the same object as a pedestrian
too. The sequence is then tracked again, so they join any pedestrian track on the same object.

:func:`walking_cyclists` is the test, :func:`relabel_detections` the pure rewrite of the
detections, :func:`track_with_class_check` both passes.
"""

from __future__ import annotations

import numpy as np

from ..geometry import iou_bev
from ..records import Boxes, Flow, Frame
from .config import TrackerConfig
from .motion import frame_times
from .tracker import track_sequence
from .trackset import TrackSet


def track_speeds(tracks: TrackSet, times: np.ndarray) -> np.ndarray:
    """``(T,)`` m/s: the larger of a track's median flow speed (BEV, the rows after its first)
    and its detections' mean speed (BEV distance from its first to its last detection over the
    time between them; 0 with one detection). The second does not depend on the flow, which a
    flow estimator may miss on a small object (ICP left walking pedestrians nearly static)."""
    n = tracks.num_tracks
    flow = np.zeros(n)
    t = tracks.row_track
    first = np.r_[True, t[1:] != t[:-1]]  # rows sorted by (track, frame): first row of each
    speed = np.linalg.norm(tracks.velocity[:, :2], axis=1)
    for k in range(n):  # walking_cyclists passes the cyclist tracks only: a handful
        rows = np.flatnonzero((t == k) & ~first)
        if rows.size:
            flow[k] = np.median(speed[rows])
    return np.maximum(flow, np.nan_to_num(tracks.detection_speed(times), nan=0.0))


def walking_cyclists(tracks: TrackSet, cfg: TrackerConfig = TrackerConfig(),
                     times: np.ndarray | None = None) -> np.ndarray:
    """``bool (T,)``: cyclist tracks of at least ``walking_min_rows`` boxes whose speed
    (:func:`track_speeds`; ``times`` per frame, s, default ``index * default_dt``) lies in
    ``(moving_speed, walking_speed]``."""
    out = np.zeros(tracks.num_tracks, bool)
    cyc = tracks.classes == "Cyclist"
    if not cyc.any():
        return out
    if times is None:
        times = np.arange(tracks.num_frames) * cfg.default_dt
    sub = tracks.select_tracks(cyc)
    rows = np.bincount(sub.row_track, minlength=sub.num_tracks)
    v = track_speeds(sub, times)
    out[np.flatnonzero(cyc)] = (rows >= cfg.walking_min_rows) & (v > cfg.moving_speed) & (
        v <= cfg.walking_speed)
    return out


def pedestrian_size(detections: list[Boxes], default: tuple[float, float, float]) -> np.ndarray:
    """``(3,)`` median ``(l, w, h)`` of the pedestrian detections of a sequence, else ``default``."""
    sizes = [d.boxes[d.classes == "Pedestrian", 3:6] for d in detections]
    sizes = np.concatenate(sizes) if sizes else np.zeros((0, 3))
    return np.median(sizes, 0) if len(sizes) else np.asarray(default, np.float64)


def relabel_detections(tracks: TrackSet, detections_world: list[Boxes], walking: np.ndarray,
                       size: np.ndarray, overlap_iou: float = 0.1) -> tuple[list[Boxes], int]:
    """The detections with those assigned to a ``walking (T,)`` track turned into pedestrians of
    ``size (l, w, h)`` (centre height moved so that the bottom stays), and removed where they
    overlap (BEV IoU > ``overlap_iou``) a pedestrian detection of the same frame; returns them and
    how many changed. A detection is found by its frame and its exact box (the tracker copies
    it)."""
    rows = np.flatnonzero(walking[tracks.row_track] & tracks.is_detection)
    if rows.size == 0:
        return detections_world, 0
    out = list(detections_world)
    changed = 0
    frames = tracks.frame_index[rows]
    for f in np.unique(frames):
        d = detections_world[f]
        want = tracks.det_boxes[rows[frames == f]]  # (k, 7)
        hit = np.all(np.abs(d.boxes[:, None, :] - want[None]) < 1e-9, axis=2).any(axis=1)
        hit &= d.classes == "Cyclist"
        if not hit.any():
            continue
        boxes = d.boxes.copy()
        bottom = boxes[hit, 2] - boxes[hit, 5] / 2
        boxes[hit, 3:6] = size
        boxes[hit, 2] = bottom + size[2] / 2
        classes = np.where(hit, "Pedestrian", d.classes)  # (a "Cyclist"-wide dtype is too short)
        # the detector's per-class NMS let a pedestrian box and a cyclist box of the same object
        # through together: the relabelled one goes where a pedestrian box already overlaps it
        ped = np.flatnonzero(d.classes == "Pedestrian")
        drop = np.zeros(len(d), bool)
        if ped.size:
            drop[hit] = (iou_bev(boxes[hit], d.boxes[ped]) > overlap_iou).any(axis=1)
        # the detector's point count was the cyclist box's: -1 lets the tracker count the new box
        pts = None if d.num_points is None else np.where(hit, -1, d.num_points).astype(np.int32)
        out[f] = d.with_(boxes=boxes, classes=classes, num_points=pts).select(~drop)
        changed += int(hit.sum())
    return out, changed


def track_with_class_check(frames: list[Frame], detections_world: list[Boxes],
                           flows: list[Flow | None], cfg: TrackerConfig = TrackerConfig()
                           ) -> tuple[TrackSet, list[Boxes]]:
    """Track (:func:`track_sequence`); with ``cfg.walking_cyclists``, relabel the walking
    cyclists' detections and track once more. Returns the tracks and the detections they were
    built from (the input where nothing changed)."""
    tracks = track_sequence(frames, detections_world, flows, cfg)
    if not cfg.walking_cyclists:
        return tracks, detections_world
    walking = walking_cyclists(tracks, cfg, frame_times(frames, cfg.default_dt))
    if not walking.any():
        return tracks, detections_world
    size = pedestrian_size(detections_world, cfg.pedestrian_size)
    dets, changed = relabel_detections(tracks, detections_world, walking, size,
                                       cfg.walking_overlap_iou)
    if changed == 0:
        return tracks, detections_world
    return track_sequence(frames, dets, flows, cfg), dets
