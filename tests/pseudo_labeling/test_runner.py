"""Dataset-level pseudo-labelling: files per stage, resume, parallel workers, report, CLI."""

import json
from dataclasses import replace

import numpy as np
import pytest

from fast3d.data.boxes_io import read_sequence_boxes, write_sequence_boxes
from fast3d.errors import ConfigError, DataError
from fast3d.pseudo_labeling import (ALL_STAGES, PseudoLabelConfig, pseudo_label_dataset,
                                    read_stage_labels)
from fast3d.pseudo_labeling.report import write_quality_report
from fast3d.pseudo_labeling.synthetic import ToyDataset, noisy_detections


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    ds = ToyDataset(seeds=(0, 1, 2), num_frames=15, num_objects=5)
    det_dir = tmp_path_factory.mktemp("dets")
    for sid in ds.sequence_ids():
        seq = ds.sequence(sid)
        gt = [seq.frame(i).boxes for i in range(len(seq))]
        write_sequence_boxes(det_dir / f"{sid}.npz", sid, noisy_detections(gt, seed=1))
    return ds, det_dir


def test_files_resume_and_report(toy, tmp_path):
    ds, det_dir = toy
    out = tmp_path / "pl"
    done = pseudo_label_dataset(ds, det_dir, "gt", out, sequences=["toy0", "toy1"])
    assert sorted(s["sequence_id"] for s in done) == ["toy0", "toy1"]
    for st in ALL_STAGES + ("final", "ground_truth"):
        sid, per = read_sequence_boxes(out / st / "toy1.npz")
        assert sid == "toy1" and len(per) == 15
    final = read_sequence_boxes(out / "final" / "toy0.npz")[1]
    comp = read_sequence_boxes(out / "completed" / "toy0.npz")[1]
    assert [len(b) for b in final] == [len(b) for b in comp]
    assert (out / "bev_toy0.png").stat().st_size > 1000
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["score_threshold"] == 0.8
    # resume: finished sequences are skipped, missing ones done
    (out / "final" / "toy1.npz").unlink()
    again = pseudo_label_dataset(ds, det_dir, "gt", out)
    assert sorted(s["sequence_id"] for s in again) == ["toy1", "toy2"]
    assert pseudo_label_dataset(ds, det_dir, "gt", out) == []
    # resuming with other settings would mix two runs' labels: refused, nothing removed
    with pytest.raises(ConfigError, match=r"holds 3 sequences pseudo-labelled with other settings "
                                          r"\(config, flow_source\) than .*config.json records"):
        pseudo_label_dataset(ds, det_dir, "zero", out, PseudoLabelConfig(score_threshold=0.5))
    assert len(list((out / "final").glob("*.npz"))) == 3
    rec = json.loads((out / "config.json").read_text())
    assert rec["flow_source"] == "gt" and rec["dataset"].startswith("ToyDataset:")
    # a detections folder re-made by `fast3d detect` (its detect.json changed) is a change too
    (det_dir / "detect.json").write_text('{"model": "another", "tta": null}')
    with pytest.raises(ConfigError, match=r"other settings \(detections\)"):
        pseudo_label_dataset(ds, det_dir, "gt", out)
    (det_dir / "detect.json").unlink()
    # a folder written by older code (the source's device, no TTA fields, no smoothing
    # settings) still resumes
    ref = {k: v for k, v in rec["config"]["refinement"].items()
           if k not in ("smooth_window", "smooth_min_detections")}
    old = dict(rec, detections={"path": rec["detections"]["path"], "format": "fast3d",
                                "device": "cpu"}, config=dict(rec["config"], refinement=ref))
    (out / "config.json").write_text(json.dumps(old))
    assert pseudo_label_dataset(ds, det_dir, "gt", out) == []
    # ... but not with the smoothing on: those labels would differ
    pl = PseudoLabelConfig()
    (out / "config.json").write_text(json.dumps(old))
    with pytest.raises(ConfigError, match=r"other settings \(config\)"):
        pseudo_label_dataset(ds, det_dir, "gt", out,
                             replace(pl, refinement=replace(pl.refinement, smooth_window=0.5)))
    labels, gt, ids = read_stage_labels(out)
    assert ids == ["toy0", "toy1", "toy2"] and len(gt) == 45 and len(labels["raw"]) == 45
    rep = write_quality_report(out)
    assert set(rep["stages"]) == set(ALL_STAGES)
    assert (out / "quality.md").read_text().startswith("# Pseudo-label quality")


def test_parallel_workers_match_serial(toy, tmp_path):
    ds, det_dir = toy
    ids = ["toy0", "toy2"]
    pseudo_label_dataset(ds, det_dir, "gt", tmp_path / "a", workers=1, plot_sequence=None,
                         sequences=ids)
    pseudo_label_dataset(ds, det_dir, "gt", tmp_path / "b", workers=2, plot_sequence=None,
                         sequences=ids)
    for sid in ids:
        a = read_sequence_boxes(tmp_path / "a" / "final" / f"{sid}.npz")[1]
        b = read_sequence_boxes(tmp_path / "b" / "final" / f"{sid}.npz")[1]
        for x, y in zip(a, b):
            np.testing.assert_allclose(x.boxes, y.boxes)


def test_missing_detections_and_bad_flow_source(toy, tmp_path):
    ds, det_dir = toy
    with pytest.raises(DataError, match="no detections"):
        pseudo_label_dataset(ds, tmp_path, "gt", tmp_path / "o")
    with pytest.raises(DataError, match="does not exist"):
        pseudo_label_dataset(ds, tmp_path / "nope", "gt", tmp_path / "o")
    with pytest.raises(ConfigError, match="flow source"):
        pseudo_label_dataset(ds, det_dir, "pointpwc", tmp_path / "o2")
