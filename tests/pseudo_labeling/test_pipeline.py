"""Pseudo-label pipeline of one sequence: stages, frames, and the improvement it exists for."""

import numpy as np
import pytest

from fast3d.errors import ConfigError
from fast3d.pseudo_labeling import (ALL_STAGES, PseudoLabelConfig, generate_pseudo_labels,
                                    quality, threshold_detections)
from fast3d.pseudo_labeling.synthetic import noisy_detections, toy_sequence
from fast3d.records import Boxes


@pytest.fixture(scope="module")
def scene():
    frames, flows = toy_sequence(40, 10, seed=2)
    gt = [f.boxes for f in frames]
    return frames, flows, gt, noisy_detections(gt, seed=0)


def test_all_stages_sensor_frame_with_track_ids(scene):
    frames, flows, gt, dets = scene
    out = generate_pseudo_labels(frames, dets, flows)
    assert tuple(out) == ALL_STAGES
    for name, per in out.items():
        assert len(per) == len(frames)
        assert all(b.frame == "sensor" for b in per)
    assert all((b.scores >= 0.8).all() for b in out["thresholded"])
    for name in ALL_STAGES[2:]:
        assert all((b.track_ids >= 0).all() for b in out[name])
    n = {k: sum(len(b) for b in v) for k, v in out.items()}
    assert n["filtered"] <= n["tracked"] and n["corrected"] == n["filtered"]
    assert n["recovered"] >= n["corrected"] and n["completed"] >= n["recovered"]


def test_final_pseudo_labels_beat_thresholded_detections(scene):
    frames, flows, gt, dets = scene
    out = generate_pseudo_labels(frames, dets, flows)
    q_thr = quality(out["thresholded"], gt)["Vehicle"]["all"]
    q_fin = quality(out["completed"], gt)["Vehicle"]["all"]
    assert q_fin["recall"] >= q_thr["recall"] + 0.2
    assert q_fin["precision"] >= q_thr["precision"]


def test_threshold_and_fov():
    frames, _ = toy_sequence(1, 1)
    d = Boxes(np.array([[10.0, 0, 0, 4, 2, 1.5, 0], [10, 0, 0, 4, 2, 1.5, 0], [0, 10, 0, 4, 2, 1.5, 0]]),
              ["Vehicle"] * 3, [0.9, 0.5, 0.95])
    kept = threshold_detections(frames, [d], PseudoLabelConfig())[0]
    assert kept.scores.tolist() == [pytest.approx(0.9)]
    kept = threshold_detections(frames, [d], PseudoLabelConfig(fov_deg=None))[0]
    assert len(kept) == 2


def test_bad_input(scene):
    frames, flows, gt, dets = scene
    with pytest.raises(ValueError, match="detection sets"):
        generate_pseudo_labels(frames, dets[:-1], flows)
    world = [d.with_(frame="world") for d in dets]
    with pytest.raises(ValueError, match="sensor"):
        generate_pseudo_labels(frames, world, flows)
    with pytest.raises(ConfigError):
        PseudoLabelConfig(score_threshold=1.5)


def test_a_walking_cyclist_comes_out_as_a_pedestrian():
    """The tracked stage is the tracker's after its class check: a "cyclist" walking at 1.4 m/s
    is labelled a pedestrian at every stage after thresholding; switched off, it stays a
    cyclist."""
    from dataclasses import replace

    from fast3d.pseudo_labeling.synthetic import detections_from_gt, line_scene
    frames, flows = line_scene(15, velocity=(1.4, 0.0), cls="Cyclist", size=(1.7, 0.6, 1.7))
    dets = detections_from_gt(frames, np.ones(15, bool))
    out = generate_pseudo_labels(frames, dets, flows)
    assert {c for b in out["thresholded"] for c in b.classes} == {"Cyclist"}
    for stage in ("tracked", "completed"):
        assert {c for b in out[stage] for c in b.classes} == {"Pedestrian"}
    cfg = PseudoLabelConfig()
    off = replace(cfg, tracker=replace(cfg.tracker, walking_cyclists=False))
    out = generate_pseudo_labels(frames, dets, flows, off)
    assert {c for b in out["completed"] for c in b.classes} == {"Cyclist"}
