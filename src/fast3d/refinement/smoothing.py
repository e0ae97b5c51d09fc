"""Track smoothing (not in the paper): each box's centre from a local fit of its track's detections.

The tracker's state (Sec. 3.2) is the confidence-weighted mean of the flow-predicted box and the
assigned detection. Track and detection confidences near 1 make that a 50 / 50 average, so a
track whose mean flow falls short of the object's motion (sparse objects, a wrong first
estimate) stays about the shortfall behind its detections on every frame. Offline, the whole
track is known: each box's centre (x, y) becomes the value at its own time of a least-squares
line through the centres of the track's *detections* within ``+-window`` seconds (constant
velocity over the window). That averages the detections' noise and carries no lag. A box is
left as it is where the window holds fewer than ``min_detections`` detections, or where its
time lies outside the span of those detections (no extrapolation past a track's ends).

Size, height, heading and every other field are unchanged; the correction (Sec. 3.3) runs after
this. Vectorised: windowed sums over each track's detections sorted by time, found with one
``searchsorted`` per bound.
"""

from __future__ import annotations

import numpy as np

from ..errors import Fast3DError
from ..tracking.trackset import TrackSet


def _windowed(cum: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Sums of the rows ``lo:hi`` from a cumulative sum with a leading zero row."""
    return cum[hi] - cum[lo]


def smooth_centres(tracks: TrackSet, times: np.ndarray, window: float,
                   min_detections: int = 3) -> TrackSet:
    """Each box's centre (x, y) from a line fit of its track's detection centres in time.

    Args:
        tracks: tracks in the world frame.
        times: ``float (F,)`` seconds of each frame of the sequence.
        window: half-width of the fit's time window, seconds (``0``: return ``tracks``).
        min_detections: fewest detections in a window for its box to be moved (>= 2).
    Returns:
        the tracks with the smoothed centres. ``det_boxes`` keep the detections, also on rows
        without one (whose ``boxes`` then differ from them, as after the size correction).
    """
    if window < 0 or min_detections < 2:
        raise Fast3DError(f"smoothing needs window >= 0 and min_detections >= 2, got {window} / "
                          f"{min_detections}")
    if window == 0 or not tracks.is_detection.any():
        return tracks
    times = np.asarray(times, np.float64)
    if times.shape != (tracks.num_frames,):
        raise Fast3DError(f"{times.shape[0]} frame times for tracks over {tracks.num_frames} frames")
    rt = tracks.row_track
    t_abs = times[tracks.frame_index]
    start = np.full(tracks.num_tracks, np.inf)
    np.minimum.at(start, rt, t_abs)
    t = t_abs - start[rt]  # (R,) seconds since the track's first box: small, well conditioned
    span = float(t.max()) + 2.0 * window + 1.0  # one track's times never reach the next's key
    d = np.flatnonzero(tracks.is_detection)
    d = d[np.lexsort((t[d], rt[d]))]
    key = rt[d] * span + t[d]  # (D,) ascending
    eps = 1e-6
    lo = np.searchsorted(key, rt * span + t - window - eps, side="left")
    hi = np.searchsorted(key, rt * span + t + window + eps, side="right")
    n = hi - lo
    # centres about each track's first detection: running sums of world coordinates (UTM-sized
    # in some datasets) would lose millimetres to centimetres of their digits
    ref = np.zeros((tracks.num_tracks, 2))
    first_det = np.r_[True, rt[d][1:] != rt[d][:-1]]
    ref[rt[d][first_det]] = tracks.det_boxes[d[first_det], :2]
    x, y = t[d], tracks.det_boxes[d, :2] - ref[rt[d]]
    zero = np.zeros((1,))
    c1 = np.concatenate([zero, np.cumsum(x)])
    c2 = np.concatenate([zero, np.cumsum(x * x)])
    cy = np.concatenate([np.zeros((1, 2)), np.cumsum(y, axis=0)])
    cxy = np.concatenate([np.zeros((1, 2)), np.cumsum(x[:, None] * y, axis=0)])
    # sums about each row's own time u = x - t: the fit's intercept is the value at the row
    sx = _windowed(c1, lo, hi)
    s1 = sx - n * t
    s2 = _windowed(c2, lo, hi) - 2.0 * t * sx + n * t * t
    sy = _windowed(cy, lo, hi)
    suy = _windowed(cxy, lo, hi) - t[:, None] * sy
    det = n * s2 - s1 * s1
    first, last = x[np.minimum(lo, len(d) - 1)], x[np.maximum(hi - 1, 0)]  # (valid where n > 0)
    ok = (n >= min_detections) & (det > 1e-9) & (first <= t + eps) & (last >= t - eps)
    boxes = tracks.boxes.copy()
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = (s2[:, None] * sy - s1[:, None] * suy) / det[:, None]
    boxes[ok, :2] = centre[ok] + ref[rt[ok]]
    return tracks.with_rows(boxes=boxes)
