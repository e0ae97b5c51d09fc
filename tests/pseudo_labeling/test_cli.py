"""``fast3d pseudo-label`` on the real KITTI tracking sample (skipped without ../shared/data)."""

from pathlib import Path

import pytest

from fast3d.cli.main import main
from fast3d.data import open_dataset
from fast3d.data.boxes_io import read_sequence_boxes, write_sequence_boxes
from fast3d.pseudo_labeling.synthetic import noisy_detections

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "kitti_tracking_mini"


@pytest.mark.skipif(not DATA.exists(), reason=f"real data sample not found at {DATA}")
def test_cli_on_kitti_sample_with_exports(tmp_path, capsys):
    ds = open_dataset(DATA, format="kitti-tracking")
    sid = ds.sequence_ids()[0]
    seq = ds.sequence(sid)
    gt = [seq.frame(i).boxes for i in range(len(seq))]
    write_sequence_boxes(tmp_path / "dets" / f"{sid}.npz", sid, noisy_detections(gt, seed=3))
    out = tmp_path / "out"
    rc = main(["pseudo-label", "--data", str(DATA), "--format", "kitti-tracking", "--detections",
               str(tmp_path / "dets"), "--flow", "zero", "--out", str(out), "--workers", "1",
               "--export", "kitti-tracking", "pcdet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| thresholded |" in text and "| completed |" in text
    assert len(read_sequence_boxes(out / "final" / f"{sid}.npz")[1]) == len(seq)
    lines = (out / "kitti_tracking" / f"{sid}.txt").read_text().splitlines()
    n_final = sum(len(b) for b in read_sequence_boxes(out / "final" / f"{sid}.npz")[1])
    assert len(lines) == n_final
    assert (out / "pseudo_labels.pkl").exists() and (out / "quality.json").exists()


def test_cli_bad_input(tmp_path, capsys):
    rc = main(["pseudo-label", "--data", str(tmp_path / "missing"), "--detections", str(tmp_path),
               "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "does not exist" in capsys.readouterr().err


def test_cli_config_file(tmp_path, capsys, monkeypatch):
    """``--config`` sets any pipeline field over the paper's defaults; the flags override it."""
    import fast3d.pseudo_labeling.runner as runner
    seen = {}

    def fake(dataset, dets, flow, out, cfg, **kw):
        seen["cfg"] = cfg
        return []
    monkeypatch.setattr(runner, "pseudo_label_dataset", fake)
    cfg_file = tmp_path / "pl.yaml"
    cfg_file.write_text("score_threshold: 0.7\nrefinement: {size_top_k: 6}\n")
    args = ["pseudo-label", "--data", str(tmp_path), "--detections", str(tmp_path), "--out",
            str(tmp_path / "o"), "--config", str(cfg_file), "--no-report", "--workers", "1"]
    assert main(args) == 0
    assert seen["cfg"].score_threshold == 0.7 and seen["cfg"].refinement.size_top_k == 6
    assert seen["cfg"].refinement.min_track_frames == 5  # untouched fields keep the paper's values
    assert main(args + ["--score-threshold", "0.9", "--fov", "180"]) == 0
    assert seen["cfg"].score_threshold == 0.9 and seen["cfg"].fov_deg is None
    assert seen["cfg"].refinement.smooth_window == 0.0
    assert main(args + ["--smooth-window", "0.5"]) == 0
    assert seen["cfg"].refinement.smooth_window == 0.5 and seen["cfg"].refinement.size_top_k == 6
    assert seen["cfg"].refinement.square_classes == ("Pedestrian",)  # the default
    assert main(args + ["--square-classes"]) == 0  # none: the paper's sizes
    assert seen["cfg"].refinement.square_classes == ()
    assert main(args + ["--square-classes", "Pedestrian", "Cyclist"]) == 0
    assert seen["cfg"].refinement.square_classes == ("Pedestrian", "Cyclist")
    assert main(args + ["--square-classes", "Pedestrians"]) == 2
    assert "square_classes" in capsys.readouterr().err
    cfg_file.write_text("refinement: {size_top_kk: 6}\n")
    assert main(args) == 2
    assert "size_top_kk" in capsys.readouterr().err


def test_cli_model_tta_settings(tmp_path, capsys, monkeypatch):
    """``--tta-horizontal(-classes)`` reach a ``--model`` source, and only such a source."""
    import fast3d.pseudo_labeling.runner as runner
    seen = []
    monkeypatch.setattr(runner, "pseudo_label_dataset",
                        lambda dataset, dets, *a, **k: seen.append(dets) or [])
    base = ["pseudo-label", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--no-report",
            "--workers", "1"]
    assert main(base + ["--model", str(tmp_path)]) == 0
    assert main(base + ["--model", str(tmp_path), "--tta-horizontal"]) == 0
    assert main(base + ["--model", str(tmp_path), "--tta-horizontal-classes", "Pedestrian"]) == 0
    assert main(base + ["--model", str(tmp_path), "--tta-merge", "tightest"]) == 0
    assert main(base + ["--model", str(tmp_path), "--tta-merge", "tightest", "--score-threshold", "0.9"]) == 0
    assert [(d.format, d.tta_vertical, d.tta_horizontal_classes, d.tta_merge, d.tta_min_score)
            for d in seen] == [
        ("model", True, (), "nms", 0.8), ("model", False, (), "nms", 0.8),
        ("model", True, ("Pedestrian",), "nms", 0.8), ("model", True, (), "tightest", 0.8),
        ("model", True, (), "tightest", 0.9)]  # the merge chooses what the threshold keeps
    assert main(base + ["--detections", str(tmp_path), "--tta-horizontal"]) == 2
    assert "needs --model" in capsys.readouterr().err
    assert main(base + ["--detections", str(tmp_path), "--tta-merge", "tightest"]) == 2
    assert "--tta-merge needs --model" in capsys.readouterr().err
    assert main(base + ["--model", str(tmp_path), "--tta-horizontal-classes", "Bus"]) == 2
    assert "unknown classes ['Bus']" in capsys.readouterr().err
