"""``detect_dataset``'s folder record: a resume never mixes two detectors' output."""

import json

import numpy as np
import pytest

from fast3d.data.boxes_io import read_sequence_boxes
from fast3d.detection.infer import check_detection_folder, detect_dataset, detection_record
from fast3d.errors import ConfigError
from fast3d.records import Boxes

simulator = pytest.importorskip("fast3d.simulator")


class ConstantDetector:
    """One box per frame whose score names the detector; dies on the ``die_at``-th call."""

    def __init__(self, score: float, die_at: int | None = None):
        self.score, self.die_at, self.calls = score, die_at, 0

    def detect(self, frames):
        self.calls += 1
        if self.calls == self.die_at:
            raise KeyboardInterrupt  # a killed run
        return [Boxes(np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]]), np.array(["Vehicle"]),
                      np.array([self.score], dtype=np.float32)) for _ in frames]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return simulator.simulate_dataset("kitti-like", tmp_path_factory.mktemp("sim") / "d",
                                      sequences=3, frames=2, seed=0)


def _scores(out):
    return {p.stem: round(float(read_sequence_boxes(p)[1][0].scores[0]), 3)
            for p in sorted(out.glob("*.npz"))}


def test_killed_overwrite_resumes_without_mixing(data, tmp_path):
    out = tmp_path / "dets"
    detect_dataset(ConstantDetector(0.1), data, out, settings={"model": "A"})
    assert set(_scores(out).values()) == {0.1}
    assert json.loads((out / "detect.json").read_text()) == {"model": "A", "tta": None}
    with pytest.raises(ConfigError, match=r"holds 3 detection files, but detect.json records "
                                          r"other settings \(model\)"):
        detect_dataset(ConstantDetector(0.2), data, out, settings={"model": "B"})
    with pytest.raises(KeyboardInterrupt):  # model B's overwrite dies on the second sequence
        detect_dataset(ConstantDetector(0.2, die_at=2), data, out, settings={"model": "B"},
                       overwrite=True, batch_size=2)
    assert set(_scores(out).values()) == {0.2}  # A's files went before B's record was written
    detect_dataset(ConstantDetector(0.2), data, out, settings={"model": "B"})  # the resume
    assert set(_scores(out).values()) == {0.2} and len(_scores(out)) == 3


def test_overwrite_of_some_sequences_and_old_folders(data, tmp_path):
    out = tmp_path / "dets"
    detect_dataset(ConstantDetector(0.1), data, out, settings={"model": "A"})
    ids = sorted(_scores(out))
    rec_b = detection_record(None, {"model": "B"})
    with pytest.raises(ConfigError, match="would keep 2 others made with the old settings"):
        check_detection_folder(out, ids[:1], rec_b, overwrite=True)
    assert check_detection_folder(out, ids, detection_record(None, {"model": "A"}), False) == []
    (out / "detect.json").unlink()  # written by a version without the record
    with pytest.raises(ConfigError, match="missing or unreadable"):
        check_detection_folder(out, ids, rec_b, overwrite=False)
    assert len(check_detection_folder(out, ids, rec_b, overwrite=True)) == 3


def test_detection_record_names_the_tightest_merge_only_where_it_is_used():
    from fast3d.detection import TTAConfig
    old = detection_record(TTAConfig(), {"model": "A"})["tta"]
    assert "merge" not in old and "tight_share" not in old  # as folders written before it
    tight = detection_record(TTAConfig(merge="tightest"), {"model": "A"})["tta"]
    assert tight["merge"] == "tightest" and tight["tight_share"] == 1.0
