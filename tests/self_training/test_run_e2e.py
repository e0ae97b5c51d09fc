"""One small end-to-end run of ``fast3d run`` (tiny detector, a few simulated frames).

The detections FAST3D pseudo-labels from are replaced by noisy ground truth (a stand-in for a
source model that detects something after one epoch); everything else is real: simulator,
training with re-training from the current model, flow, tracking, refinement, evaluation, report,
and resuming a killed run.
"""

import json
from dataclasses import replace

import pytest

pytest.importorskip("fast3d.simulator")
pytest.importorskip("fast3d.detection")

from fast3d.detection.config import DetectorConfig, GridConfig, TrainConfig  # noqa: E402
from fast3d.self_training import run as R  # noqa: E402
from fast3d.self_training.config import (FAST3D, MethodConfig, RunConfig,  # noqa: E402
                                         SelfTrainingConfig, SimulationConfig)
from fast3d.self_training import steps as S  # noqa: E402

TINY = TrainConfig(detector=DetectorConfig(
    grid=GridConfig(pillar_size=0.8, x_range=(0.0, 51.2), y_range=(-25.6, 25.6)),
    pillar_channels=8, layer_nums=(1, 1), layer_channels=(8, 16), upsample_channels=(16, 16),
    head_channels=16), epochs=1, batch_size=2)


def _cfg():
    sim = SimulationConfig(source_train_sequences=1, source_val_sequences=0, target_train_sequences=1,
                           target_val_sequences=1, frames=6)
    methods = (replace(FAST3D, tta=False, flow="zero"),
               MethodConfig("Kalman tracker", labels="kalman", tta=False, flow="zero",
                            epochs_per_cycle=2))
    return RunConfig(preset="test", simulation=sim, self_training=SelfTrainingConfig(max_cycles=1, epochs_per_cycle=1),
                     methods=methods, statistical_normalization=False, device="cpu")


class _NoisyGT:
    def detect(self, frames):
        from fast3d.pseudo_labeling.synthetic import NoiseConfig, noisy_detections
        return noisy_detections([f.boxes for f in frames], NoiseConfig(fp_per_frame=0.5), seed=0)


@pytest.fixture()
def patched(monkeypatch):
    monkeypatch.setattr(R.Run, "train_cfg", lambda self, head: TINY)
    orig = R.Run.detect_stage

    def detect_stage(self, name, model, tta, fit_labels=None, shared_passes=False, **tta_settings):
        # noisy GT has no scaled versions: the unscaled pass only
        return orig(self, name, model, False, fit_labels, shared_passes=shared_passes)
    monkeypatch.setattr(R.Run, "_detector", lambda self, model, calibrated=True: _NoisyGT())
    monkeypatch.setattr(R.Run, "detect_stage", detect_stage)
    yield
    monkeypatch.setattr(R.Run, "detect_stage", orig)


def test_run_end_to_end_and_resume(tmp_path, patched, monkeypatch):
    out = tmp_path / "run"
    lines = []
    # first attempt is "killed" while training FS
    real_train = S.train

    def dying(samples, cfg, out_dir, *a, **k):
        if "fs" in str(out_dir):
            raise KeyboardInterrupt
        return real_train(samples, cfg, out_dir, *a, **k)
    monkeypatch.setattr(S, "train", dying)
    with pytest.raises(KeyboardInterrupt):
        R.run_main(_cfg(), out, log=lines.append, progress=False)
    assert (out / "center/fast3d/cycle1/train/done.json").is_file()
    assert not (out / "center/fs/train/done.json").exists()
    monkeypatch.setattr(S, "train", real_train)

    lines.clear()
    # (the number of worker processes, like the device, may differ on resume)
    report = R.run_main(replace(_cfg(), workers=1), out, log=lines.append, progress=False)
    assert any("[center/so/train] done earlier, skipped" in l for l in lines)
    assert any("[center/fs/train] started" in l for l in lines)
    res = json.loads((out / "report/results.json").read_text())
    methods = res["detectors"]["center"]["methods"]
    assert set(methods) == {"SO", "FAST3D", "Kalman tracker", "FS"}
    for name in ("FAST3D", "Kalman tracker"):
        assert len(methods[name]["cycles"]) == 1 and methods[name]["cycles"][0]["num_labels"] > 0
    fast = methods["FAST3D"]
    q = fast["pseudo_label_quality"]["cycle1"]
    assert q["completed"]["precision"] is not None and q["raw"]["count"] >= q["thresholded"]["count"]
    assert (out / "config.yaml").is_file()
    text = report.read_text()
    assert "Table 1" in text and "Kalman tracker" in text
    assert (out / "report/bev_pseudo_labels.png").is_file()
    # the re-trained model started from the source model: its detector is unchanged but for the
    # size prior, refitted to the pseudo-labels' class means (the source's where a class has none)
    from dataclasses import replace as _replace

    from fast3d.detection.checkpoint import read_run_config
    so_cfg = read_run_config(out / "center/so/train/model")
    st_cfg = read_run_config(out / "center/fast3d/cycle1/train/model")
    assert _replace(st_cfg.detector, anchor_sizes=so_cfg.detector.anchor_sizes) == so_cfg.detector
    assert st_cfg.lr == SelfTrainingConfig().lr and st_cfg.detector.anchor_sizes != so_cfg.detector.anchor_sizes
    # ... and from its weights (Sec. 3.4: each cycle re-trains the current model)
    from fast3d.detection.checkpoint import load_checkpoint
    from fast3d.detection.train import weights_digest
    so_weights = weights_digest(load_checkpoint(out / "center/so/train/model")["model"])
    assert load_checkpoint(out / "center/fast3d/cycle1/train/model")["init_digest"] == so_weights
    # a method's own epochs per cycle replace the run's (1 here)
    assert st_cfg.epochs == 1 and read_run_config(out / "center/kalman_tracker/cycle1/train/model").epochs == 2
    assert "Epochs per cycle set per method: Kalman tracker: 2." in text

    from fast3d.errors import ConfigError
    with pytest.raises(ConfigError, match="different config"):
        R.run_main(replace(_cfg(), seed=5), out, log=lines.append, progress=False)


def test_run_with_imported_models(tmp_path, patched, monkeypatch):
    """A user's trained source model (and FS model) replace the trained ones; the source model
    is calibrated on the source val split inside the run, not in the user's folder."""
    from fast3d.detection import train_detector
    from fast3d.detection.calibration import FILE
    from fast3d.simulator import simulate_dataset
    from fast3d.detection import DatasetSamples
    data = simulate_dataset("kitti-like", tmp_path / "src", sequences=1, frames=4, seed=3)
    user = train_detector(DatasetSamples(data), TINY, tmp_path / "user_model", progress=False)
    sim = SimulationConfig(source_train_sequences=0, source_val_sequences=1, target_train_sequences=1,
                           target_val_sequences=1, frames=6)
    cfg = RunConfig(preset="test", simulation=sim, self_training=SelfTrainingConfig(max_cycles=1, epochs_per_cycle=1),
                    methods=(replace(FAST3D, tta=False, flow="zero"),), device="cpu",
                    source_model=str(user), fully_supervised_model=str(user),
                    statistical_normalization=True, statistical_normalization_model=str(user))
    real_train = S.train

    def no_so_fs(samples, c, out_dir, *a, **k):
        assert not any(f"/{m}/" in str(out_dir) for m in ("so", "fs", "sn"))
        return real_train(samples, c, out_dir, *a, **k)
    monkeypatch.setattr(S, "train", no_so_fs)
    out = tmp_path / "run"
    R.run_main(cfg, out, log=lambda m: None, progress=False)
    res = json.loads((out / "report/results.json").read_text())
    assert set(res["detectors"]["center"]["methods"]) == {"SO", "FAST3D", "FS", "SN"}
    assert res["detectors"]["center"]["methods"]["SN"]["imported_from"] == str(user)
    assert (out / "center/so/train/model" / FILE).is_file() and not (user / FILE).exists()
    # the re-trained model keeps the source model's calibration
    assert (out / "center/fast3d/cycle1/train/model" / FILE).is_file()
    from fast3d.errors import Fast3DError
    with pytest.raises(Fast3DError, match="center-head model, the run.s detector is anchor"):
        bad = replace(cfg, detector_heads=("anchor",))
        R.run_main(bad, tmp_path / "run2", log=lambda m: None, progress=False)


@pytest.mark.parametrize("when,vertical", [("first", True), ("all", True), ("all", False)])
def test_tta_runs_on_the_source_model_only_by_default(tmp_path, patched, monkeypatch, when, vertical):
    calls = []
    patched_detect = R.Run.detect_stage

    def recording(self, name, model, tta, fit_labels=None, vertical=True, horizontal_classes=(),
                  merge="nms", shared_passes=False):
        calls.append((name, tta, vertical, shared_passes))
        return patched_detect(self, name, model, tta, fit_labels, shared_passes=shared_passes)
    monkeypatch.setattr(R.Run, "detect_stage", recording)
    method = replace(FAST3D, flow="zero", tta_cycles=when, tta_vertical=vertical)
    cfg = replace(_cfg(), methods=(method,),
                  self_training=SelfTrainingConfig(max_cycles=2, min_cycles=2, epochs_per_cycle=1),
                  fully_supervised=False)
    R.run_main(cfg, tmp_path / "run", log=lambda m: None, progress=False)
    # a method whose TTA keeps the height gets its own source-model detections
    assert calls[0] == ("center/so/detect_tta" + ("" if vertical else "_xy"), True, vertical, True)
    assert calls[1] == ("center/fast3d/cycle2/detect", when == "all", vertical, False)
    assert (tmp_path / "run/center/so/passes/1/done.json").is_file()  # cycle 1 merged from passes


@pytest.mark.parametrize("recalibrate", [True, False])
def test_retrained_models_refit_their_calibration_on_their_pseudo_labels(tmp_path, patched, recalibrate):
    """Cycle 2's detections come from the cycle-1 model with its calibration refitted against the
    cycle-1 pseudo-labels (label-free), or inherited from the source model when switched off."""
    from fast3d.detection.calibration import FILE
    cfg = replace(_cfg(), methods=(replace(FAST3D, tta=False, flow="zero"),),
                  self_training=SelfTrainingConfig(max_cycles=2, min_cycles=2, epochs_per_cycle=1,
                                                   recalibrate=recalibrate),
                  fully_supervised=False)
    out = tmp_path / "run"
    R.run_main(cfg, out, log=lambda m: None, progress=False)
    store = R.StageStore(out)
    res = store.result("center/fast3d/cycle2/detect")
    if res is None:  # the tiny model had no pseudo-labels for a second cycle
        pytest.skip("no cycle 2 on the tiny data")
    model = out / "center/fast3d/cycle1/train/model"
    raw = sorted((out / "center/fast3d/cycle2/detect/raw").glob("*.npz"))
    if recalibrate:
        assert "calibration" in res and raw and (model / FILE).is_file()
        saved = json.loads((model / FILE).read_text())["classes"]
        assert {k: [v["a"], v["b"]] for k, v in saved.items()} == res["calibration"]["params"]
    else:
        assert "calibration" not in res and not raw


def test_fully_supervised_epochs(tmp_path, patched):
    """FS may train more epochs than the source model (its split is usually smaller)."""
    cfg = replace(_cfg(), methods=(replace(FAST3D, tta=False, flow="zero"),), fully_supervised_epochs=2)
    out = tmp_path / "run"
    R.run_main(cfg, out, log=lambda m: None, progress=False)
    epochs = {k: len(json.loads((out / f"center/{k}/train/model/train_log.json").read_text())["history"])
              for k in ("so", "fs")}
    assert epochs == {"so": 1, "fs": 2}


def test_the_detector_preset_may_be_a_training_yaml(tmp_path):
    """A run trains its source and FS models with a ``fast3d train --config`` file's settings."""
    path = tmp_path / "two_stage.yaml"
    path.write_text("preset: quick\nlr: 0.002\ndetector: {refiner: {iou_score: true}}\n")
    run = R.Run(replace(_cfg(), detector_preset=str(path), source_epochs=3), tmp_path / "run")
    for head in ("center", "anchor"):
        cfg = run.train_cfg(head)
        assert cfg.detector.head == head and cfg.detector.refiner.iou_score
        assert cfg.lr == 0.002 and cfg.epochs == 3
    assert not R.Run(_cfg(), tmp_path / "run2").train_cfg("center").detector.refiner.iou_score


class _ExtentDetector:
    """A scale-aware stand-in: per frame a Vehicle and a Pedestrian box from the cloud's extent,
    scored by it, so each test-time pass finds something else. Counts its forward passes."""

    calls = 0

    def detect(self, frames):
        import numpy as np
        from fast3d.records import Boxes
        type(self).calls += 1
        out = []
        for f in frames:
            p = f.points[:, :3].astype(float)
            ext = np.ptp(p, axis=0)
            box = [*p.mean(0), 4.0, 2.0, float(ext[2]) / 4, 0.0]
            score = float(np.clip(ext[2] / 10.0, 0.0, 1.0))
            out.append(Boxes(np.array([box, [box[0] + 5, box[1], box[2], 0.8, 0.6, 1.7, 0.0]]),
                             np.array(["Vehicle", "Pedestrian"]), scores=np.array([score, 1 - score])))
        return out


def test_tta_variants_share_the_source_models_forward_passes(tmp_path, monkeypatch):
    """The paper's TTA, x-y TTA for pedestrians, x-y TTA, no TTA and the tightest merge detect
    from the same stored
    passes of the calibrated source model: each pass runs once, and each merge equals
    detect_tta on the model."""
    import shutil

    import numpy as np
    from fast3d.detection import TTAConfig, detect_tta
    loads = []  # the calibrated flag of every model loaded
    monkeypatch.setattr(R.Run, "_detector", lambda self, model, calibrated=True:
                        loads.append(calibrated) or _ExtentDetector())
    _ExtentDetector.calls = 0
    logs = []
    run = R.Run(_cfg(), tmp_path / "run", log=logs.append, progress=False)
    run.simulate()
    seqs = run.split("target_train")
    variants = {"detect_tta": (True, {}),
                "detect_tta_xy_pedestrian": (True, {"horizontal_classes": ("Pedestrian",)}),
                "detect_tta_xy": (True, {"vertical": False}),
                "detect_1x": (False, {}),
                "detect_tta_tightest": (True, {"merge": "tightest"})}
    dirs = {k: run.detect_stage(f"center/so/{k}", tmp_path / "model", tta, shared_passes=True, **kw)
            for k, (tta, kw) in variants.items()}
    passes = sorted(p.name for p in (tmp_path / "run/center/so/passes").iterdir())
    assert passes == ["0.8_xy", "0.8_xyz", "1", "1.2_xy", "1.2_xyz"]
    # calibrated, loaded once by each variant with passes of its own (the first two)
    assert _ExtentDetector.calls == 5 * len(seqs) and loads == [True, True]
    for k, (tta, kw) in variants.items():
        tcfg = (TTAConfig(score_threshold=0.0, **kw) if tta
                else TTAConfig(scales=(1.0,), score_threshold=0.0))
        got = S.read_box_folder(dirs[k], [q.sequence_id for q in seqs])
        for seq, per in zip(seqs, got):
            want = detect_tta(_ExtentDetector(), S.frames_of(seq), tcfg)
            assert len(per) == len(want) == len(seq)
            for g, w in zip(per, want):
                np.testing.assert_array_equal(g.boxes, w.boxes, err_msg=k)
                np.testing.assert_array_equal(g.scores, w.scores, err_msg=k)
                assert g.classes.tolist() == w.classes.tolist(), k
    # the merges differ (the per-class variant's pedestrians come from the x-y passes)
    a, b = (S.read_box_folder(dirs[k], [seqs[0].sequence_id])[0] for k in ("detect_tta", "detect_tta_xy_pedestrian"))
    assert any(x.boxes.tolist() != y.boxes.tolist() for x, y in zip(a, b))
    # resuming: a finished merge is kept without its passes, and their time still counts
    shutil.rmtree(tmp_path / "run/center/so/passes/1.2_xyz")
    again = R.Run(_cfg(), tmp_path / "run", log=logs.append, progress=False)
    before = _ExtentDetector.calls
    again.detect_stage("center/so/detect_tta", tmp_path / "model", True, shared_passes=True)
    assert _ExtentDetector.calls == before and logs[-1].endswith("[center/so/detect_tta] done earlier, skipped")
    assert {"center/so/passes/0.8_xyz", "center/so/passes/1"} <= set(again.store.timings)
    # a pass killed half-way is finished, not restarted: only its missing sequences run
    shutil.rmtree(tmp_path / "run/center/so/detect_tta")
    before = _ExtentDetector.calls
    again.detect_stage("center/so/detect_tta", tmp_path / "model", True, shared_passes=True)
    assert _ExtentDetector.calls == before + len(seqs)  # 1.2_xyz again, the other two kept
