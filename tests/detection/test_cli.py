"""``fast3d train`` / ``fast3d calibrate`` / ``fast3d detect`` on a tiny simulated dataset, and their bad input."""

import json
from dataclasses import replace

import pytest
import yaml

from fast3d.cli.main import main
from fast3d.data.boxes_io import read_sequence_boxes
from fast3d.detection import load_config
from fast3d.detection.checkpoint import load_checkpoint, read_run_config
from fast3d.detection.train import weights_digest

simulator = pytest.importorskip("fast3d.simulator")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    return simulator.simulate_dataset("kitti-like", root / "data", sequences=1, frames=3, seed=0)


def _tiny_yaml(path):
    path.write_text(yaml.safe_dump({
        "preset": "quick", "epochs": 1, "batch_size": 2,
        "detector": {"pillar_channels": 8, "layer_nums": [1, 1], "layer_channels": [8, 16],
                     "upsample_channels": [8, 8], "head_channels": 8,
                     "grid": {"x_range": [0.0, 51.2], "y_range": [-25.6, 25.6], "pillar_size": 0.8},
                     "refiner": {"enabled": False}},
    }))
    return path


def test_train_then_detect(tmp_path, dataset, capsys):
    cfg = _tiny_yaml(tmp_path / "tiny.yaml")
    run = tmp_path / "run"
    assert main(["train", "--data", str(dataset), "--config", str(cfg), "--out", str(run),
                 "--device", "cpu", "--threads", "1"]) == 0
    assert (run / "checkpoint.pt").is_file() and (run / "config.yaml").is_file()
    assert main(["calibrate", "--model", str(run), "--data", str(dataset), "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert (run / "calibration.json").is_file() and "Vehicle:" in out and "detections" in out
    dets = tmp_path / "dets"
    assert main(["detect", "--model", str(run), "--data", str(dataset), "--out", str(dets),
                 "--tta", "--tta-threshold", "0.0", "--threads", "1",
                 "--pcdet-pkl", str(tmp_path / "ps.pkl")]) == 0
    assert (tmp_path / "ps.pkl").is_file()
    files = sorted(dets.glob("*.npz"))
    assert len(files) == 1
    sid, per_frame = read_sequence_boxes(files[0])
    assert len(per_frame) == 3 and all(b.frame == "sensor" for b in per_frame)
    # the folder records its settings: a resume with the same ones skips, other ones are
    # refused (one line, nothing lost) unless --overwrite
    rec = json.loads((dets / "detect.json").read_text())
    assert rec["model"] == str(run.resolve()) and rec["tta"]["horizontal_classes"] == []
    same = ["detect", "--model", str(run), "--data", str(dataset), "--out", str(dets),
            "--tta", "--tta-threshold", "0.0", "--threads", "1"]
    stamp = files[0].stat().st_mtime_ns
    assert main(same) == 0 and files[0].stat().st_mtime_ns == stamp
    capsys.readouterr()
    assert main(same + ["--tta-horizontal-classes", "Pedestrian"]) == 2
    err = capsys.readouterr().err
    assert "detect.json records other settings (tta)" in err and "--overwrite" in err
    assert files[0].stat().st_mtime_ns == stamp
    assert main(same + ["--tta-horizontal-classes", "Pedestrian", "--overwrite"]) == 0
    assert json.loads((dets / "detect.json").read_text())["tta"]["horizontal_classes"] == ["Pedestrian"]
    assert "merge" not in rec["tta"]  # the paper's NMS: recorded as before the option existed
    assert main(same + ["--tta-merge", "tightest", "--overwrite"]) == 0
    assert json.loads((dets / "detect.json").read_text())["tta"]["merge"] == "tightest"
    assert len(read_sequence_boxes(files[0])[1]) == 3
    assert main(same[:-5] + ["--threads", "1"]) == 2  # no TTA now: refused as well
    assert "other settings (tta)" in capsys.readouterr().err
    # the record names the model's files: a re-calibration into the same folder is a change
    assert len(rec["checkpoint"]) == 16 and rec["calibration"] is not None
    # fine-tuning: the model's (tiny) detector replaces the preset's (but for the second stage
    # the preset enables, added), the training settings are the preset's, and the weights start
    # from the model's
    ft = tmp_path / "ft"
    assert main(["train", "--data", str(dataset), "--config", "quick", "--out", str(ft),
                 "--init-from", str(run), "--epochs", "1", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert f"from {run}" in out and "calibration is not carried over" in out
    tuned, base = read_run_config(ft), read_run_config(run)
    assert tuned.detector.refiner == load_config("quick").detector.refiner
    assert replace(tuned.detector, refiner=base.detector.refiner) == base.detector
    assert tuned.batch_size == load_config("quick").batch_size
    assert load_checkpoint(ft)["init_digest"] == weights_digest(load_checkpoint(run)["model"])
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "ft2"),
                 "--init-from", str(run), "--head", "anchor", "--threads", "1"]) == 2
    assert "center head" in capsys.readouterr().err
    # a second stage the config enables is added to the model, then gains its IoU score
    for name, refiner in (("two", {"enabled": True, "points": 16, "channels": 8}),
                          ("scored", {"enabled": True, "points": 16, "channels": 8, "iou_score": True})):
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump({"preset": "quick", "frozen": ["encoder", "backbone", "head"],
                                        "detector": {"refiner": refiner}}))
        assert main(["train", "--data", str(dataset), "--config", str(path), "--out",
                     str(tmp_path / name), "--init-from", str(run), "--epochs", "1",
                     "--threads", "1"]) == 0
        run = tmp_path / name
        got = read_run_config(run).detector
        assert got.refiner.enabled and got.refiner.iou_score == (name == "scored")
        assert replace(got, refiner=base.detector.refiner) == base.detector
    # a model whose second stage the preset's cannot start from (it would lose the IoU score and
    # the width) keeps its own
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "kept"),
                 "--init-from", str(run), "--epochs", "1", "--threads", "1"]) == 0
    assert read_run_config(tmp_path / "kept").detector.refiner == got.refiner


def test_bad_input_exits_2(tmp_path, dataset, capsys):
    assert main(["detect", "--model", str(tmp_path / "nope"), "--data", str(dataset),
                 "--out", str(tmp_path / "d")]) == 2
    assert "config.yaml" in capsys.readouterr().err
    assert main(["train", "--data", str(dataset), "--config", "huge", "--out",
                 str(tmp_path / "r")]) == 2
    assert main(["train", "--data", str(dataset), "--labels", str(tmp_path / "none"),
                 "--out", str(tmp_path / "r")]) == 2
    assert main(["train", "--data", str(dataset), "--device", "tpu", "--out",
                 str(tmp_path / "r")]) == 2
    assert main(["calibrate", "--model", str(tmp_path / "nope"), "--data", str(dataset)]) == 2


def test_detect_tta_settings_reach_the_detector(tmp_path, dataset, monkeypatch, capsys):
    import fast3d.detection
    import fast3d.detection.infer
    seen = []
    monkeypatch.setattr(fast3d.detection, "load_detector", lambda *a, **k: object())
    monkeypatch.setattr(fast3d.detection.infer, "detect_dataset",
                        lambda det, data, out, tta=None, **k: seen.append(tta) or [])
    base = ["detect", "--model", "m", "--data", str(dataset), "--out", str(tmp_path / "o"),
            "--threads", "1"]
    assert main(base + ["--tta"]) == 0
    assert main(base + ["--tta", "--tta-horizontal", "--tta-threshold", "0.5"]) == 0
    assert main(base) == 0
    assert seen[0].vertical and seen[0].score_threshold == 0.8
    assert not seen[1].vertical and seen[1].score_threshold == 0.5
    assert seen[2] is None
    assert main(base + ["--tta", "--tta-horizontal-classes", "Pedestrian"]) == 0
    assert seen[3].vertical and seen[3].horizontal_classes == ("Pedestrian",)
    assert main(base + ["--tta-horizontal"]) == 2  # meaningless without --tta: refused
    assert "--tta-horizontal needs --tta" in capsys.readouterr().err
    assert main(base + ["--tta", "--tta-horizontal-classes", "Truck"]) == 2
    assert "unknown classes ['Truck']" in capsys.readouterr().err
    assert main(base + ["--tta", "--tta-horizontal", "--tta-horizontal-classes", "Cyclist"]) == 2
    assert main(base + ["--tta-threshold", "0.5"]) == 2
    assert "--tta-threshold needs --tta" in capsys.readouterr().err
    # the classes are a set: order and repeats do not change the folder's record
    assert main(base + ["--tta", "--tta-horizontal-classes", "Pedestrian", "Cyclist", "Cyclist"]) == 0
    assert seen[-1].horizontal_classes == ("Cyclist", "Pedestrian")
