import numpy as np
import pytest

from fast3d.errors import ConfigError, Fast3DError
from fast3d.refinement import RefinementConfig, refine, smooth_centres

from .conftest import build_tracks

TIMES = np.arange(20) * 0.1


def moving_track(track=1, frames=range(20), speed=10.0, lag=0.5, y=0.0, det=None):
    """A vehicle at ``speed`` m/s along x whose tracker state lags its detections by ``lag`` m."""
    rows = [{"track": track, "frame": f, "det": True if det is None else det(f),
             "box": [speed * 0.1 * f - lag, y, 0.0, 4, 2, 1.5, 0.0]} for f in frames]
    ts = build_tracks(rows)
    truth = np.array([[speed * 0.1 * f, y] for f in frames])
    dets = ts.boxes.copy()
    dets[:, :2] = truth
    return ts.with_rows(det_boxes=dets), truth


def test_lagging_state_moves_onto_the_detections_line():
    ts, truth = moving_track()
    out = smooth_centres(ts, TIMES, window=0.5)
    np.testing.assert_allclose(out.boxes[:, :2], truth, atol=1e-9)
    np.testing.assert_array_equal(out.boxes[:, 2:], ts.boxes[:, 2:])  # size, z, yaw unchanged
    np.testing.assert_array_equal(out.det_boxes, ts.det_boxes)  # the detections are kept


def test_noise_is_averaged_over_the_window():
    ts, truth = moving_track(lag=0.0)
    rng = np.random.default_rng(0)
    noisy = ts.det_boxes.copy()
    noisy[:, :2] += rng.normal(0, 0.2, (len(ts), 2))
    ts = ts.with_rows(det_boxes=noisy, boxes=noisy.copy())
    out = smooth_centres(ts, TIMES, window=0.5)
    err_before = np.abs(ts.boxes[:, :2] - truth).mean()
    err_after = np.abs(out.boxes[:, :2] - truth).mean()
    assert err_after < 0.6 * err_before


def test_window_zero_is_the_papers_refinement():
    ts, _ = moving_track()
    assert smooth_centres(ts, TIMES, window=0.0) is ts
    predicted_only, _ = moving_track(det=lambda f: False)  # no detection to fit: unchanged
    assert smooth_centres(predicted_only, TIMES, window=0.5) is predicted_only


def test_no_extrapolation_past_the_detections_and_too_few_left_alone():
    # detections only on frames 0-9; frames 10-19 are flow-predicted
    ts, truth = moving_track(det=lambda f: f < 10)
    out = smooth_centres(ts, TIMES, window=0.5)
    np.testing.assert_allclose(out.boxes[:10, :2], truth[:10], atol=1e-9)
    np.testing.assert_array_equal(out.boxes[10:], ts.boxes[10:])
    # a gap between detections is interpolated (frames 0, 3, ..., 18 detected; 19 is past them)
    ts, truth = moving_track(det=lambda f: f % 3 == 0)
    out = smooth_centres(ts, TIMES, window=0.5, min_detections=2)
    np.testing.assert_allclose(out.boxes[:19, :2], truth[:19], atol=1e-9)
    np.testing.assert_array_equal(out.boxes[19], ts.boxes[19])
    # fewer than min_detections in the window: unchanged
    out = smooth_centres(ts, TIMES, window=0.15, min_detections=3)
    np.testing.assert_array_equal(out.boxes, ts.boxes)


def _direct_fit(ts, times, window, min_detections):
    """The same smoothing, one row at a time with ``np.linalg.lstsq`` (the reference)."""
    out = ts.boxes.copy()
    t = times[ts.frame_index]
    for r in range(len(ts)):
        same = (ts.track_id == ts.track_id[r]) & ts.is_detection
        near = same & (np.abs(t - t[r]) <= window + 1e-6)
        if near.sum() < min_detections or not t[near].min() - 1e-6 <= t[r] <= t[near].max() + 1e-6:
            continue
        a = np.stack([np.ones(near.sum()), t[near] - t[r]], 1)
        if np.linalg.matrix_rank(a) < 2:
            continue
        out[r, :2] = np.linalg.lstsq(a, ts.det_boxes[near, :2], rcond=None)[0][0]
    return out


@pytest.mark.parametrize("seed", range(6))
def test_matches_a_direct_least_squares_fit(seed):
    """Noisy detections, tracks starting late, gaps, a track without detections, windows on
    frame times and far-away world coordinates."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(4):
        start, length = int(rng.integers(0, 15)), int(rng.integers(1, 25))
        for f in range(start, min(start + length, 40)):
            rows.append({"track": k, "frame": f, "det": bool(rng.random() < 0.6) and k != 3,
                         "box": [5e5 + 3.0 * f + rng.normal(0, 0.3), 4e6 + k * 10.0, 0, 4, 2, 1.5, 0]})
    ts = build_tracks(rows, num_frames=40)
    dets = ts.boxes.copy()
    dets[:, :2] += rng.normal(0, 0.2, (len(ts), 2))
    ts = ts.with_rows(det_boxes=dets)
    times = np.arange(40) * 0.1 + 100.0
    window, k = [0.2, 0.3, 0.5, 0.25, 1.0, 0.1][seed], 2 + seed % 3
    out = smooth_centres(ts, times, window, k)
    np.testing.assert_allclose(out.boxes, _direct_fit(ts, times, window, k), atol=1e-6, rtol=0)


def test_tracks_do_not_mix():
    from fast3d.tracking import TrackSet
    a, ta = moving_track(track=1, speed=10.0, lag=0.5, y=0.0)
    b, tb = moving_track(track=2, speed=-5.0, lag=-0.3, y=8.0)
    both = TrackSet.concatenate([a, b])
    out = smooth_centres(both, TIMES, window=0.3)
    np.testing.assert_allclose(out.boxes[:, :2], np.concatenate([ta, tb]), atol=1e-9)


def test_bad_arguments_fail_with_one_line():
    ts, _ = moving_track()
    with pytest.raises(Fast3DError, match="frame times"):
        smooth_centres(ts, TIMES[:5], window=0.5)
    with pytest.raises(Fast3DError, match="window"):
        smooth_centres(ts, TIMES, window=-1.0)
    with pytest.raises(ConfigError, match="smooth_window"):
        RefinementConfig(smooth_window=-0.1)
    with pytest.raises(ConfigError, match="smooth_min_detections"):
        RefinementConfig(smooth_min_detections=1)


def test_refine_smooths_before_filtering():
    """End to end: a car whose flow is half its motion; the tracker's state falls behind its
    exact detections, and the smoothed boxes are back on them."""
    from dataclasses import replace as dc_replace

    from fast3d.geometry import transform_boxes
    from fast3d.pseudo_labeling.synthetic import detections_from_gt, line_scene
    from fast3d.tracking import track_sequence
    frames, flows = line_scene(20, velocity=(10.0, 0.0))
    short = [dc_replace(f, flow=0.5 * f.flow) if f is not None else None for f in flows]
    dets = [d.with_(boxes=transform_boxes(d.boxes, f.pose), frame="world")
            for f, d in zip(frames, detections_from_gt(frames, np.ones(20, bool)))]
    ts = track_sequence(frames, dets, short)
    assert ts.num_tracks == 1
    truth = np.array([transform_boxes(f.boxes.boxes, f.pose)[0, :2] for f in frames])
    plain = refine(ts, frames, short, RefinementConfig())
    smooth = refine(ts, frames, short, RefinementConfig(smooth_window=0.5))
    np.testing.assert_array_equal(smooth["tracked"].boxes, ts.boxes)  # the tracker's own output
    lag = np.abs(plain["filtered"].boxes[:, 0] - truth[:, 0])
    assert lag[5:].min() > 0.1  # the state stays behind (half the step missing each frame)
    np.testing.assert_allclose(smooth["filtered"].boxes[:, :2], truth, atol=1e-6)
