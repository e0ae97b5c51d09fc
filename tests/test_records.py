"""Records validate on construction and are immutable."""

import numpy as np
import pytest

from fast3d.records import CLASS_NAMES, Boxes, Flow, Frame, RecordError


def _boxes(n=3):
    return Boxes(np.tile([1.0, 2, 0, 4, 2, 1.5, 0.1], (n, 1)), ["Vehicle"] * n,
                 scores=np.linspace(0.5, 1, n))


def test_boxes_defaults_select_concat():
    b = _boxes()
    assert len(b) == 3 and b.track_ids.tolist() == [-1] * 3 and b.num_points.dtype == np.int32
    assert b.select(b.scores > 0.6).boxes.shape == (2, 7)
    c = Boxes.concatenate([b, Boxes.empty()])
    assert len(c) == 3 and c.class_ids.tolist() == [0, 0, 0]
    assert len(Boxes.empty()) == 0 and CLASS_NAMES[0] == "Vehicle"
    with pytest.raises(ValueError):
        b.boxes[0, 0] = 5.0  # frozen arrays


@pytest.mark.parametrize("kwargs, match", [
    (dict(boxes=np.zeros((2, 6)), classes=["Vehicle"] * 2), r"\(N, 7\)"),
    (dict(boxes=np.zeros((2, 7)), classes=["Vehicle"]), "classes"),
    (dict(boxes=np.zeros((1, 7)), classes=["Car"]), "unknown class"),
    (dict(boxes=np.full((1, 7), np.nan), classes=["Vehicle"]), "NaN"),
    (dict(boxes=np.zeros((1, 7)), classes=["Vehicle"], scores=[0.1, 0.2]), "scores"),
    (dict(boxes=np.zeros((1, 7)), classes=["Vehicle"], frame="camera"), "frame"),
])
def test_boxes_bad_input(kwargs, match):
    with pytest.raises(RecordError, match=match):
        Boxes(**kwargs)


def test_frame_validation_and_ids():
    f = Frame(np.zeros((10, 4)), np.eye(4), 0.1, "seq", 3, point_features=("intensity",))
    assert f.frame_id == "seq/000003" and f.xyz.shape == (10, 3) and f.points.dtype == np.float32
    assert len(Frame(np.zeros((0, 3)), np.eye(4), 0, "s", 0)) == 0
    pts = np.zeros((5, 3)); pts[2, 1] = np.nan
    with pytest.raises(RecordError, match="NaN"):
        Frame(pts, np.eye(4), 0, "s", 0)
    with pytest.raises(RecordError, match="orthonormal"):
        Frame(np.zeros((1, 3)), np.diag([2.0, 1, 1, 1]), 0, "s", 0)
    with pytest.raises(RecordError, match="feature"):
        Frame(np.zeros((1, 4)), np.eye(4), 0, "s", 0)


def test_flow_validation():
    fl = Flow(np.zeros((4, 3)), instance_ids=[-1, 0, 0, 1])
    assert fl.valid.all() and fl.dt == 0.1
    with pytest.raises(RecordError, match="instance_ids"):
        Flow(np.zeros((4, 3)), instance_ids=[1, 2])
    with pytest.raises(RecordError, match="dt"):
        Flow(np.zeros((1, 3)), dt=0)


def test_check_class_names():
    from fast3d.errors import ConfigError
    from fast3d.records import check_class_names
    check_class_names(("Vehicle", "Cyclist"), "x")
    with pytest.raises(ConfigError, match=r"^x: unknown classes \['Car'\]"):
        check_class_names(["Car", "Vehicle"], "x")
    with pytest.raises(ConfigError, match="expected a list of class names"):
        check_class_names("Pedestrian", "x")  # not split into letters
