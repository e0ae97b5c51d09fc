"""The refinement pipeline of FAST3D (Sec. 3.3): filter, correct, recover, complete backwards.

:func:`refine` returns every stage's tracks, so each step's effect can be inspected:

==============  ===========================================================================
``tracked``     the flow-aware tracker's output (Sec. 3.2)
``filtered``    hit ratio >= 0.3, >= 5 frames, some detection with > 15 points (with
                ``smooth_window``, the centres first fitted to the tracks' detections; not in
                the paper)
``corrected``   top-3 mean size everywhere; mean position and heading for static vehicles;
                empty tails after the last detection trimmed, heights and
                centre heights measured from the points (not in the paper)
``recovered``   ``corrected`` plus the removed tracks recovered by flow consistency (corrected;
                not in the paper: re-anchored on their detections, tails cut where their
                flow stops agreeing with their detections' motion, rows on an object that
                already has a kept track dropped, and rows mostly inside a larger box of
                another recovered track)
``completed``   ``recovered`` extended backwards in time with reversed flow (not in the
                paper: while the box's flow agrees with the track's detected motion)
==============  ===========================================================================
"""

from __future__ import annotations

import numpy as np

from ..errors import Fast3DError
from ..records import Flow, Frame
from ..tracking.motion import frame_times
from ..tracking.threads import single_threaded
from ..tracking.trackset import TrackSet
from .backward import backward_complete
from .config import RefinementConfig
from .correction import correct_tracks, trim_empty_tails
from .filtering import filter_tracks
from .height import height_from_points
from .recovery import (drop_duplicate_rows, drop_rows_inside_larger, recover_tracks,
                       trim_recovered_tails)
from .smoothing import smooth_centres

#: the stages :func:`refine` returns, in order
STAGES: tuple[str, ...] = ("tracked", "filtered", "corrected", "recovered", "completed")


@single_threaded
def refine(tracks: TrackSet, frames: list[Frame], flows: list[Flow | None],
           cfg: RefinementConfig = RefinementConfig()) -> dict[str, TrackSet]:
    """Run all refinement steps of Sec. 3.3 on one sequence's tracks (world frame).

    Args:
        tracks: output of :func:`fast3d.tracking.track_sequence`.
        frames, flows: the sequence (as given to the tracker).
        cfg: refinement configuration.
    Returns:
        stage name (:data:`STAGES`) -> tracks after that stage.
    """
    if tracks.num_frames != len(frames):
        raise Fast3DError(f"tracks cover {tracks.num_frames} frames, the sequence has {len(frames)}")
    times = frame_times(frames, cfg.motion.default_dt)
    smoothed = smooth_centres(tracks, times, cfg.smooth_window, cfg.smooth_min_detections)
    filtered, removed = filter_tracks(smoothed, cfg)
    corrected, _ = correct_tracks(filtered, times, cfg)
    rec, _, _ = recover_tracks(removed, frames, flows, cfg)
    rec = trim_recovered_tails(rec, times, cfg)
    rec, _ = correct_tracks(rec, times, cfg)
    if cfg.trim_empty_tails:
        corrected, rec = trim_empty_tails(corrected), trim_empty_tails(rec)
    corrected, rec = height_from_points([corrected, rec], frames, flows, cfg)
    corrected = drop_rows_inside_larger(corrected, cfg.duplicate_inside)
    rec = drop_duplicate_rows(rec, corrected, cfg.recovery_duplicate_iou,
                              cfg.recovery_duplicate_inside)
    rec = drop_rows_inside_larger(rec, cfg.recovery_duplicate_inside)
    recovered = TrackSet.concatenate([corrected, rec])
    completed = backward_complete(recovered, frames, flows, cfg)
    return {"tracked": tracks, "filtered": filtered, "corrected": corrected,
            "recovered": recovered, "completed": completed}


def stage_summary(stages: dict[str, TrackSet]) -> dict[str, dict[str, int]]:
    """Tracks, boxes, and boxes by origin per stage (for reports)."""
    out = {}
    for name, ts in stages.items():
        out[name] = {"tracks": ts.num_tracks, "boxes": len(ts),
                     "detection_boxes": int(ts.is_detection.sum()),
                     "recovered_boxes": int((ts.origin == 1).sum()),
                     "backward_boxes": int((ts.origin == 2).sum())}
    return out
