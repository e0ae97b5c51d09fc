import numpy as np
import pytest

from fast3d.records import CLASS_NAMES
from fast3d.self_training.artifacts import read_box_folder, write_box_folder
from fast3d.self_training.config import FAST3D, MethodConfig
from fast3d.self_training.steps import final_stage, pseudo_labels, retrain_config

synthetic = pytest.importorskip("fast3d.pseudo_labeling.synthetic")


@pytest.fixture(scope="module")
def scene():
    frames, flows = synthetic.toy_sequence(num_frames=12, num_objects=5, seed=3)
    dets = synthetic.noisy_detections([f.boxes for f in frames], seed=1)
    return frames, dets, list(flows)


def _n(per_frame):
    return sum(len(b) for b in per_frame)


def test_methods_produce_their_stages(scene):
    frames, dets, flows = scene
    fast = pseudo_labels(frames, dets, flows, FAST3D)
    assert list(fast)[:2] == ["raw", "thresholded"] and "completed" in fast
    assert all(len(v) == len(frames) for v in fast.values())
    assert all(b.frame == "sensor" for b in fast["completed"])
    naive = pseudo_labels(frames, dets, flows, MethodConfig("Naive ST", labels="naive"))
    assert set(naive) == {"raw", "thresholded"} and final_stage(MethodConfig("n", labels="naive")) == "thresholded"
    assert all((b.scores >= 0.8).all() for b in naive["thresholded"])
    kal = pseudo_labels(frames, dets, flows, MethodConfig("Kalman tracker", labels="kalman"))
    assert set(kal) == set(fast)
    assert _n(kal["tracked"]) > 0


def test_ablations_drop_their_step(scene):
    frames, dets, flows = scene
    full = pseudo_labels(frames, dets, flows, FAST3D)
    no_bc = pseudo_labels(frames, dets, flows, MethodConfig("a", backward_completion=False))
    assert _n(no_bc["completed"]) == _n(full["recovered"])
    no_rec = pseudo_labels(frames, dets, flows, MethodConfig("b", recovery=False))
    assert _n(no_rec["recovered"]) == _n(full["corrected"])
    none = pseudo_labels(frames, dets, flows, MethodConfig("c", recovery=False, backward_completion=False))
    assert _n(none["completed"]) == _n(full["corrected"])


def test_a_methods_square_classes_reach_the_refinement(scene):
    frames, dets, flows = scene
    got = pseudo_labels(frames, dets, flows, MethodConfig("q", square_classes=CLASS_NAMES))
    plain = pseudo_labels(frames, dets, flows, FAST3D)
    boxes = np.concatenate([b.boxes for b in got["completed"]])
    assert len(boxes) and np.allclose(boxes[:, 3], boxes[:, 4])  # square footprints
    ref = np.concatenate([b.boxes for b in plain["completed"]])
    assert not np.allclose(ref[:, 3], ref[:, 4])
    for a, b in zip(got["tracked"], plain["tracked"]):  # the tracker is untouched
        np.testing.assert_array_equal(a.boxes, b.boxes)


def test_a_methods_smoothing_window_reaches_the_refinement(scene):
    from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig, generate_tracks, stages_to_sensor
    frames, dets, flows = scene
    got = pseudo_labels(frames, dets, flows, MethodConfig("s", smooth_window=0.5))
    plain = pseudo_labels(frames, dets, flows, FAST3D)
    pl = MethodConfig("s", smooth_window=0.5).pseudo_label_config(PseudoLabelConfig())
    want = stages_to_sensor(frames, generate_tracks(frames, dets, flows, pl)[1])
    for a, b in zip(got["filtered"], want["filtered"]):
        np.testing.assert_array_equal(a.boxes, b.boxes)
    moved = [np.abs(a.boxes[:, :2] - b.boxes[:, :2]).max() for a, b in
             zip(got["filtered"], plain["filtered"]) if len(a) and len(a) == len(b)]
    assert moved and max(moved) > 0  # the window changed some centres; "tracked" did not
    for a, b in zip(got["tracked"], plain["tracked"]):
        np.testing.assert_array_equal(a.boxes, b.boxes)


def test_artifact_roundtrip(tmp_path, scene):
    frames, dets, flows = scene
    write_box_folder(tmp_path / "d", "toy/1", dets[:4])
    got = read_box_folder(tmp_path / "d", ["toy/1"])[0]
    assert [len(b) for b in got] == [len(b) for b in dets[:4]]
    from fast3d.errors import DataError
    with pytest.raises(DataError):
        read_box_folder(tmp_path / "d", ["missing"])


def test_flow_split_writes_a_flow_folder_that_resumes(tmp_path):
    """The run's flow stage writes the format of ``fast3d flow`` (read by ``fast3d pseudo-label
    --flow``) and skips the frames it already has."""
    from fast3d.flow.interface import make_estimator
    from fast3d.flow.io import open_flow_folder
    from fast3d.self_training.steps import flow_split, frames_of, read_split_flows
    from fast3d.simulator import simulate_dataset
    from fast3d.data import open_dataset
    ds = open_dataset(simulate_dataset("waymo-like", tmp_path / "data", sequences=1, frames=3, seed=1))
    seq = ds.sequence(ds.sequence_ids()[0])
    res = flow_split(make_estimator("zero"), [seq], tmp_path / "flows", progress=False, name="zero")
    assert res == {"sequences": 1, "frames": 3}
    folder = open_flow_folder(tmp_path / "flows")
    assert folder.frame_indices(seq.sequence_id) == [0, 1] and folder.config()["estimator"] == "zero"
    frames = frames_of(seq)
    flows = read_split_flows(tmp_path / "flows", seq, frames)
    assert flows[-1] is None and len(flows[0]) == len(frames[0].points)

    class Fails:
        def estimate(self, a, b):
            raise AssertionError("a finished frame was estimated again")
    flow_split(Fails(), [seq], tmp_path / "flows", progress=False)


def test_retrain_config_keeps_the_detector_or_clears_only_its_size_prior(tmp_path):
    from dataclasses import replace

    from fast3d.detection import PRESETS
    from fast3d.detection.config import save_config
    sizes = ((3.9, 1.6, 1.5), (0.8, 0.7, 1.8), (1.8, 0.6, 1.8))
    src = replace(PRESETS["quick"], detector=replace(PRESETS["quick"].detector, anchor_sizes=sizes,
                                                     anchor_z=(-1.0, -0.7, -0.9)))
    save_config(src, tmp_path / "config.yaml")
    kept = retrain_config(tmp_path, 4, 3e-4, 7)
    assert (kept.epochs, kept.lr, kept.seed) == (4, 3e-4, 7)
    assert kept.detector == src.detector
    refit = retrain_config(tmp_path, 4, 3e-4, 7, refit_size_prior=True)
    assert refit.detector.anchor_sizes is None
    assert replace(refit.detector, anchor_sizes=sizes) == src.detector
    # the anchor head keeps its anchors (its offsets are in units of them)
    save_config(replace(src, detector=replace(src.detector, head="anchor")), tmp_path / "config.yaml")
    assert retrain_config(tmp_path, 4, 3e-4, 7, refit_size_prior=True).detector.anchor_sizes == sizes
    # ... unless its anchors are refitted too; the center head ignores that switch
    anchors = retrain_config(tmp_path, 4, 3e-4, 7, refit_anchors=True).detector
    assert anchors.anchor_sizes is None and anchors.anchor_z == (-1.0, -0.7, -0.9)
    save_config(src, tmp_path / "config.yaml")
    assert retrain_config(tmp_path, 4, 3e-4, 7, refit_anchors=True).detector == src.detector
    save_config(replace(src, detector=replace(src.detector, head="anchor")), tmp_path / "config.yaml")
    # a source model whose second stage was added with a frozen first stage re-trains whole
    save_config(replace(src, frozen=("encoder", "backbone", "head"), refiner_epochs=6),
                tmp_path / "config.yaml")
    again = retrain_config(tmp_path, 4, 3e-4, 7)
    assert again.frozen == () and again.refiner_epochs == 0  # a cycle: the paper's 4 epochs
