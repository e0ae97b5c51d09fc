"""End-to-end: train both heads on tiny synthetic scenes, checkpoint/resume, determinism, inference."""

import json

import numpy as np
import pytest
import torch
from dataclasses import replace

from conftest import tiny_config
from fast3d.detection import detect_tta, load_detector, train_detector
from fast3d.detection.checkpoint import load_checkpoint
from fast3d.detection.train import weights_digest
from fast3d.detection.model import PillarDetector
from fast3d.detection.voxelize import crop_points, frame_points
from fast3d.errors import ConfigError
from fast3d.geometry import iou_bev
from synthetic import make_samples


@pytest.fixture(scope="module")
def samples():
    return make_samples(8, seed=0, x_max=22.0)


@pytest.mark.parametrize("head", ["center", "anchor"])
def test_train_resume_and_detect(tmp_path, samples, head):
    cfg = tiny_config(head, epochs=2)
    run = train_detector(samples, cfg, tmp_path / "run", progress=False)
    state = load_checkpoint(run)
    assert state["epoch"] == 2 and (run / "config.yaml").is_file()
    log = json.loads((run / "train_log.json").read_text())["history"]
    assert len(log) == 2 and np.isfinite(log[-1]["total"])
    # resolved anchors: the labels' mean sizes
    sizes = load_detector(run).cfg.detector.anchor_sizes
    assert sizes[0] == pytest.approx((4.0, 1.8, 1.6), abs=1e-3)
    # resume: same config -> nothing retrained; different config -> refused
    train_detector(samples, cfg, run, progress=False)
    assert load_checkpoint(run)["epoch"] == 2
    with pytest.raises(ConfigError, match="different config"):
        train_detector(samples, replace(cfg, lr=1e-4), run, progress=False)
    det = load_detector(run, device="cpu")
    frames = [f for f, _ in samples[:3]]
    out = det.detect(frames)
    assert len(out) == 3 and all(b.frame == "sensor" for b in out)
    assert all(((b.scores >= 0) & (b.scores <= 1)).all() for b in out)
    tta = detect_tta(det, frames)
    assert all((b.scores >= 0.8).all() for b in tta)


def test_deterministic_under_seed_and_resume(tmp_path, samples, monkeypatch):
    import fast3d.detection.train as train_mod
    cfg = tiny_config("center", epochs=2)
    a = train_detector(samples, cfg, tmp_path / "a", progress=False)
    # a run killed after its first checkpoint, then resumed, ends identical to a straight run
    real = train_mod.save_checkpoint

    def save_then_die(run_dir, state):
        real(run_dir, state)
        raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        train_detector(samples, cfg, tmp_path / "b", progress=False)
    monkeypatch.setattr(train_mod, "save_checkpoint", real)
    assert load_checkpoint(tmp_path / "b")["epoch"] == 1
    train_detector(samples, cfg, tmp_path / "b", progress=False)
    wa, wb = load_checkpoint(a)["model"], load_checkpoint(tmp_path / "b")["model"]
    assert load_checkpoint(tmp_path / "b")["epoch"] == 2
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_fused_inference_matches_unfused(tmp_path, samples):
    cfg = tiny_config("center", epochs=1)
    run = train_detector(samples, cfg, tmp_path / "r", progress=False)
    det = load_detector(run)
    plain = PillarDetector(det.cfg.detector)
    plain.load_state_dict(load_checkpoint(run)["model"])
    plain.eval()
    grid = det.cfg.detector.grid
    clouds = [crop_points(frame_points(f, grid), grid, 60.0) for f, _ in samples[:2]]
    with torch.no_grad():
        a, b = plain(clouds)["heatmap"], det.model(clouds)["heatmap"]
    torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_center_head_learns_synthetic_objects(tmp_path):
    train = make_samples(16, seed=0, x_max=22.0)
    cfg = replace(tiny_config("center", epochs=20), lr=5e-3)
    run = train_detector(train, cfg, tmp_path / "learn", progress=False)
    log = json.loads((run / "train_log.json").read_text())["history"]
    assert log[-1]["total"] < 0.6 * log[0]["total"]
    det = load_detector(run)
    frame, gt = make_samples(1, seed=9, x_max=20.0)[0]
    (out,) = det.detect([frame])
    veh = gt.boxes[gt.classes == "Vehicle"]
    found = out.boxes[(out.classes == "Vehicle") & (out.scores > 0.2)]
    assert len(found) and (iou_bev(veh, found).max(1) > 0.3).mean() >= 0.5


def test_no_boxes_is_an_error(tmp_path, samples):
    empty = [(f, b.select(np.zeros(len(b), bool))) for f, b in samples[:2]]
    with pytest.raises(ConfigError, match="no training sample"):
        train_detector(empty, tiny_config(), tmp_path / "e", progress=False)


def test_360_view_detects_behind_the_sensor(tmp_path, samples):
    from fast3d.detection import with_view
    from fast3d.records import Frame
    cfg = with_view(tiny_config("center", epochs=1), "360")
    assert cfg.detector.grid.x_range == (-25.6, 25.6)
    run = train_detector(samples, cfg, tmp_path / "r360", progress=False)
    det = load_detector(run)
    f = samples[0][0]
    mirrored = f.points.copy()
    mirrored[:, :2] *= -1  # the scene rotated by 180 deg: objects now behind the sensor
    back = Frame(mirrored, f.pose, f.timestamp, f.sequence_id, f.frame_index)
    grid = det.cfg.detector.grid
    kept = crop_points(frame_points(back, grid), grid, det.fov_deg)
    assert (kept[:, 0] < -5).sum() > 100  # 360 view: no field-of-view crop at detection
    (out,) = det.detect([back])
    assert out.frame == "sensor"
    with pytest.raises(ConfigError):
        with_view(cfg, "sideways")


def test_pedestrians_keep_the_window_minimum_ground_per_class(samples):
    from fast3d.detection.voxelize import ground_height_map, pillarize
    base = tiny_config("center").detector
    assert base.ground_method == "flat_mean" and base.ground_min_classes == ()  # the presets
    det = replace(base, size_prior=False, ground_min_classes=("Pedestrian",))
    model = PillarDetector(det).eval()
    f, _ = samples[0]
    pil = pillarize([crop_points(frame_points(f, det.grid), det.grid, None)], det.grid)
    ref = model.ground_reference(pil)
    assert ref.shape[1] == len(det.classes)
    s = model.backbone.stride
    low = ground_height_map(pil, det.grid, s, det.grid.height_window, "min")
    flat = ground_height_map(pil, det.grid, s, det.ground_window, "flat_mean")
    for c, name in enumerate(det.classes):
        torch.testing.assert_close(ref[:, c:c + 1], low if name == "Pedestrian" else flat)
    # one map for every class when no class is kept on the minimum
    one = PillarDetector(replace(det, ground_min_classes=())).ground_reference(pil)
    assert one.shape[1] == 1
    # decoding adds each candidate's own class map: shift the pedestrian map only
    out = model([crop_points(frame_points(f, det.grid), det.grid, None)])
    ped = det.classes.index("Pedestrian")
    shifted = dict(out, z_ref=out["z_ref"].clone())
    shifted["z_ref"][:, ped] += 1.0
    dec0, dec1 = model.head.decode(out), model.head.decode(shifted)
    assert any((c0 == ped).any() and (c0 != ped).any() for _, _, c0 in dec0)
    for (b0, _, c0), (b1, _, c1) in zip(dec0, dec1):
        dz = (b1[:, 2] - b0[:, 2]).numpy()
        np.testing.assert_allclose(dz, np.where(c0.numpy() == ped, 1.0, 0.0), atol=1e-5)


def test_anchor_head_stands_its_anchors_on_the_ground_map(samples):
    """``anchor_ground``: the z residual is taken against anchors on each cell's class ground
    (z_ref + half the anchor height); a zero residual decodes to that height, and a run saved
    without the field decodes at the fixed anchor_z as before."""
    from fast3d.detection.targets import anchor_targets
    from fast3d.detection.train import resolve_anchors
    det = resolve_anchors(tiny_config("anchor").detector, [b for _, b in samples])
    assert det.anchor_ground and det.z_reference
    model = PillarDetector(det).eval()
    f, boxes = samples[0]
    cloud = crop_points(frame_points(f, det.grid), det.grid, None)
    out = model([cloud])
    assert "z_ref" in out and out["z_ref"].shape[1] == 1  # one ground map for every class
    # zero residuals: every decoded box centre lies half its height above its cell's ground
    zero = dict(out, box=torch.zeros_like(out["box"]), cls=torch.full_like(out["cls"], 5.0))
    (dec, _, cls), = model.head.decode(zero)
    half = torch.tensor([s[2] / 2 for s in det.anchor_sizes])[cls]
    ground = model.head.ground_z(out["z_ref"])[0].reshape(-1)
    top = torch.sigmoid(zero["cls"]).reshape(-1).topk(len(dec)).indices
    torch.testing.assert_close(dec[:, 2], ground[top])
    zmap = out["z_ref"][0].reshape(1, -1).expand(len(det.classes), -1)
    assert (ground[top] - half - zmap.repeat_interleave(2, 0).reshape(-1)[top]).abs().max() < 1e-5
    # the loss' targets decode back to the boxes they were assigned to (z on the ground map)
    labels, target, _ = model.head.targets(out, [boxes])
    pos = labels > 0
    assert pos.any()
    fed = dict(out, box=target.permute(0, 1, 2, 5, 3, 4).contiguous(),
               cls=torch.where(pos, 10.0, -10.0))
    (dec, _, cls), = model.head.decode(fed)
    assert len(dec) == int(pos.sum())
    gt = torch.tensor(boxes.boxes, dtype=torch.float32)
    near = torch.cdist(dec[:, :2], gt[:, :2]).argmin(1)
    torch.testing.assert_close(dec[:, 2], gt[near, 2], atol=1e-4, rtol=0)
    torch.testing.assert_close(dec[:, 3:6], gt[near, 3:6], atol=1e-4, rtol=0)
    # an old run (no anchor_ground): no ground map; zero residuals decode at the fixed anchor_z
    old = PillarDetector(replace(det, anchor_ground=False)).eval()
    out_old = old([cloud])
    assert "z_ref" not in out_old
    zero_old = dict(out_old, box=torch.zeros_like(out_old["box"]),
                    cls=torch.full_like(out_old["cls"], 5.0))
    (dec_old, _, cls_old), = old.head.decode(zero_old)
    torch.testing.assert_close(dec_old[:, 2], torch.tensor(det.anchor_z)[cls_old])
    with pytest.raises(ConfigError, match="anchor_ground"):
        PillarDetector(replace(det, z_reference=False))


def test_init_from_starts_from_the_models_weights(tmp_path, samples):
    cfg = tiny_config("center", epochs=1)
    base = train_detector(samples, cfg, tmp_path / "base", progress=False)
    w0 = load_checkpoint(base)["model"]
    # a fine-tuning at a vanishing learning rate keeps the weights it started from; a fresh
    # training at that rate keeps its random initialisation instead
    still = replace(cfg, lr=1e-12, seed=5)
    ft = train_detector(samples, still, tmp_path / "ft", progress=False, init_from=base)
    fresh = train_detector(samples, still, tmp_path / "fresh", progress=False)
    w_ft, w_fresh = load_checkpoint(ft)["model"], load_checkpoint(fresh)["model"]
    conv = next(k for k in w0 if k.endswith("weight") and w0[k].ndim == 4)
    assert torch.allclose(w_ft[conv], w0[conv], atol=1e-6)
    assert not torch.allclose(w_fresh[conv], w0[conv], atol=1e-3)
    # a fresh optimiser and one-cycle schedule: the history holds the new epochs only
    assert len(load_checkpoint(ft)["history"]) == 1
    assert load_checkpoint(ft)["init_from"] == str(base.resolve())
    assert load_checkpoint(ft)["init_digest"] == weights_digest(w0)
    assert load_checkpoint(fresh)["init_digest"] is None
    # a resume from the same model continues (here: nothing left to train), also after both
    # folders moved; one from another model, or from scratch, is refused
    train_detector(samples, still, ft, progress=False, init_from=base)
    moved = tmp_path / "moved"
    moved.mkdir()
    base, ft = base.rename(moved / "base"), ft.rename(moved / "ft")
    train_detector(samples, still, ft, progress=False, init_from=base)
    assert load_checkpoint(ft)["epoch"] == 1
    with pytest.raises(ConfigError, match="fine-tuned from the model then at .*base, not from "):
        train_detector(samples, still, ft, progress=False, init_from=fresh)
    with pytest.raises(ConfigError, match="not from scratch"):
        train_detector(samples, still, ft, progress=False)
    with pytest.raises(ConfigError, match="trained from scratch, not from"):
        train_detector(samples, still, fresh, progress=False, init_from=base)
    # another architecture cannot start from these weights: the differing field is named
    det = load_detector(base).cfg.detector
    wide = replace(still, detector=replace(det, head_channels=det.head_channels + 8))
    with pytest.raises(ConfigError, match="head_channels"):
        train_detector(samples, wide, tmp_path / "wide", progress=False, init_from=base)
    with pytest.raises(ConfigError, match="no checkpoint.pt"):
        train_detector(samples, still, tmp_path / "x", progress=False, init_from=tmp_path / "nope")


def test_fine_tuning_resolves_the_size_prior_from_its_own_labels(tmp_path, samples):
    cfg = tiny_config("center", epochs=1)
    base = train_detector(samples, cfg, tmp_path / "base", progress=False)
    w0 = load_checkpoint(base)["model"]
    # labels a quarter larger and a fine-tuning that leaves anchor_sizes unresolved: it starts
    # from the base weights (the prior is no weight) and resolves the prior from its own labels
    big = [(f, replace(b, boxes=b.boxes * np.array([1, 1, 1, 1.25, 1.25, 1.25, 1])))
           for f, b in samples]
    still = replace(cfg, lr=1e-12, seed=5)
    assert still.detector.anchor_sizes is None
    ft = train_detector(big, still, tmp_path / "ft", progress=False, init_from=base)
    s0 = np.array(load_detector(base).cfg.detector.anchor_sizes)
    np.testing.assert_allclose(load_detector(ft).cfg.detector.anchor_sizes, 1.25 * s0, rtol=2e-3)
    w1 = load_checkpoint(ft)["model"]
    conv = next(k for k in w0 if k.endswith("weight") and w0[k].ndim == 4)
    assert torch.allclose(w1[conv], w0[conv], atol=1e-6)
    # a class without labels keeps the size its initial model had (the anchor heights stay the
    # initial model's, as self-training's retrain_config leaves them)
    cars = [(f, b.select(b.classes == "Vehicle")) for f, b in big]
    z0 = load_detector(base).cfg.detector.anchor_z
    only = train_detector(cars, replace(still, detector=replace(still.detector, anchor_z=z0)),
                          tmp_path / "cars", progress=False, init_from=base)
    s2 = np.array(load_detector(only).cfg.detector.anchor_sizes)
    np.testing.assert_allclose(s2[0], 1.25 * s0[0], rtol=2e-3)
    np.testing.assert_allclose(s2[1:], s0[1:])
    # a prior given explicitly is kept as given
    given = tuple(tuple(float(v) for v in s) for s in s0)
    fixed = replace(still, detector=replace(still.detector, anchor_sizes=given))
    kept = train_detector(big, fixed, tmp_path / "kept", progress=False, init_from=base)
    assert load_detector(kept).cfg.detector.anchor_sizes == given


@pytest.mark.parametrize("head", ["center", "anchor"])
def test_the_same_weights_decode_sizes_relative_to_the_prior(samples, head):
    from fast3d.detection.train import resolve_anchors
    det = resolve_anchors(tiny_config(head).detector, [b for _, b in samples])
    det = replace(det, score_threshold=0.0)  # untrained: every candidate decoded
    big = replace(det, anchor_sizes=tuple(tuple(1.25 * v for v in s) for s in det.anchor_sizes))
    a = PillarDetector(det).eval()
    b = PillarDetector(big).eval()
    b.load_state_dict(a.state_dict())
    cloud = crop_points(frame_points(samples[0][0], det.grid), det.grid, None)
    with torch.no_grad():
        out = a([cloud])
        (da, sa, ca), = a.head.decode(out)
        (db, sb, cb), = b.head.decode(b([cloud]))
    assert len(da) > 0
    torch.testing.assert_close(sb, sa)
    torch.testing.assert_close(db[:, 3:6], 1.25 * da[:, 3:6], rtol=1e-5, atol=1e-5)
    if head == "center":  # (the anchor head's offsets are in units of the anchor diagonal)
        torch.testing.assert_close(db[:, :2], da[:, :2])
