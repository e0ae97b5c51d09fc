"""The second, point-based stage: geometry of its inputs and targets, that it learns sizes the
first stage cannot, and how it trains beside (or after) the first stage."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import tiny_config
from fast3d.detection import load_detector, train_detector
from fast3d.detection.box_refiner import (BoxRefiner, background_proposals, decode,
                                          encode_targets, jitter_proposals, roi_points)
from fast3d.detection.checkpoint import load_checkpoint
from fast3d.detection.config import RefinerConfig
from fast3d.errors import ConfigError
from fast3d.geometry import iou_bev, iou_pairs
from synthetic import box_surface_points, make_samples


def _boxes(rng, n):
    b = np.column_stack([rng.uniform(5, 30, n), rng.uniform(-10, 10, n), rng.uniform(-1, 0, n),
                         rng.uniform(3, 5, n), rng.uniform(1.5, 2.2, n), rng.uniform(1.3, 1.9, n),
                         rng.uniform(-math.pi, math.pi, n)])
    return torch.as_tensor(b, dtype=torch.float32)


def test_targets_decode_back_to_the_boxes_and_keep_the_heading_direction():
    rng = np.random.default_rng(0)
    a, b = _boxes(rng, 50), _boxes(rng, 50)
    b[:, :2] = a[:, :2] + torch.as_tensor(rng.normal(0, 0.5, (50, 2)), dtype=torch.float32)
    back = decode(a, encode_targets(a, b))
    assert torch.allclose(back[:, :6], b[:, :6], atol=1e-4)
    # the yaw comes back modulo pi, next to the proposal's (its direction is the first stage's)
    d = torch.remainder(back[:, 6] - b[:, 6] + math.pi / 2, math.pi) - math.pi / 2
    assert torch.allclose(d, torch.zeros(50), atol=1e-4)
    assert (torch.abs(back[:, 6] - a[:, 6]) <= math.pi / 2 + 1e-5).all()
    flipped = b.clone()
    flipped[:, 6] += math.pi
    assert torch.allclose(encode_targets(a, flipped), encode_targets(a, b), atol=1e-4)


def test_roi_points_are_the_enlarged_boxs_points_in_its_frame():
    box = torch.tensor([[10.0, 2.0, -1.0, 4.0, 2.0, 1.5, math.pi / 2]])
    # in the box frame: along the heading (world +y) and across it (world -x)
    pts = torch.tensor([[10.0, 3.5, -1.0],    # 1.5 m along: inside
                        [9.0, 2.0, -1.0],     # 1.0 m across (left of heading +y is -x): +1.0
                        [10.0, 4.2, -1.0],    # 2.2 m along: inside only with the 0.3 m margin
                        [10.0, 4.4, -1.0],    # 2.4 m: outside
                        [10.0, 2.0, 0.5]])    # 1.5 m up: outside (0.75 + 0.3)
    loc, valid = roi_points(pts, box, margin=0.3, k=8)
    got = loc[0][valid[0]]
    assert valid.sum() == 3
    expect = torch.tensor([[1.5, 0.0, 0.0], [0.0, 1.0, 0.0], [2.2, 0.0, 0.0]])
    for e in expect:
        assert torch.isclose(got, e, atol=1e-5).all(1).any()
    assert (loc[0][~valid[0]] == 0).all()
    # at most k points, chosen the same way under the same generator
    many = torch.cat([pts[:1]] * 20)
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    l1, v1 = roi_points(many, box, 0.3, 5, g())
    l2, v2 = roi_points(many, box, 0.3, 5, g())
    assert v1.sum() == 5 and torch.equal(l1, l2) and torch.equal(v1, v2)
    # under a seeded generator a box's points do not depend on the other boxes
    spread = torch.cat([pts[:1] + torch.tensor([0.0, 0.1 * i, 0.0]) for i in range(-10, 10)])
    alone = roi_points(spread, box, 0.3, 5, g())[0][0]
    other = box.clone()
    other[0, 1] += 0.5  # overlaps the first box
    beside = roi_points(spread, torch.cat([other, box]), 0.3, 5, g())[0][1]
    assert torch.equal(alone, beside) and len(torch.unique(alone[:, 0])) == 5
    seeds = {tuple(roi_points(spread, box, 0.3, 5, torch.Generator().manual_seed(k))[0][0, :, 0]
                   .sort().values.tolist()) for k in range(6)}
    assert len(seeds) > 1  # another seed, another subset
    # no points or no boxes: empty, not an error
    _, v = roi_points(pts[:0], box, 0.3, 4)
    assert v.shape == (1, 4) and not v.any()
    assert roi_points(pts, box[:0], 0.3, 4)[0].shape == (0, 4, 3)


def test_jittered_proposals_scatter_around_their_boxes():
    rng = np.random.default_rng(1)
    boxes = _boxes(rng, 200).numpy().astype(np.float64)
    boxes[:, 3] = 6.0  # far from the class mean
    cls = np.zeros(200, np.int64)
    prior = np.array([[3.9, 1.6, 1.5]])
    props, idx = jitter_proposals(boxes, cls, prior, 3, rng)
    assert props.shape == (600, 7) and (idx == np.repeat(np.arange(200), 3)).all()
    err = np.linalg.norm(props[:, :2] - boxes[idx, :2], axis=1)
    assert 0.1 < np.median(err) < 1.0
    at_prior = np.abs(np.log(props[:, 3] / prior[0, 0])) < 0.22
    assert 0.3 < at_prior.mean() < 0.9  # about half start from the class mean


def _surface_scene(rng, n=8):
    """``n`` (<= 8) vehicle-like boxes of varied size 8 m apart, each with points on its sides
    and top."""
    boxes = _boxes(rng, n).numpy().astype(np.float64)
    boxes[:, 0] = 8.0 + 8.0 * (np.arange(n) % 4)
    boxes[:, 1] = -4.0 + 8.0 * (np.arange(n) // 4)
    pts = np.concatenate([box_surface_points(b, rng, 150) for b in boxes])
    return torch.as_tensor(pts), boxes


STEPS = 400


def _fit(net: BoxRefiner, scene, prior: np.ndarray, rng: np.random.Generator) -> None:
    """``STEPS`` Adam steps of ``net``'s loss on one-class scenes drawn by ``scene(rng)``."""
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(STEPS):
        pts, boxes = scene(rng)
        loss = sum(net.loss([pts], [boxes], [np.zeros(len(boxes), np.int64)], prior, rng).values())
        opt.zero_grad()
        loss.backward()
        opt.step()


def test_the_refiner_learns_the_sizes_a_class_mean_misses():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    cfg = RefinerConfig(enabled=True, points=64, channels=32, proposals=2)
    net = BoxRefiner(cfg, num_classes=1)
    prior = np.array([[4.0, 1.85, 1.6]])
    _fit(net, _surface_scene, prior, rng)
    test = np.random.default_rng(99)
    outs, trues, props_l = [], [], []
    for _ in range(5):
        pts, boxes = _surface_scene(test)
        props = torch.as_tensor(boxes, dtype=torch.float32).clone()
        props[:, 3:6] = torch.as_tensor(prior[0], dtype=torch.float32)  # a first stage at the mean
        outs.append(net.refine(pts.float(), props, torch.zeros(8, dtype=torch.long),
                               torch.as_tensor(np.log(prior), dtype=torch.float32))[0][:, 3])
        trues.append(torch.as_tensor(boxes[:, 3], dtype=torch.float32))
        props_l.append(props[:, 3])
    out_l, true_l, prop_l = torch.cat(outs), torch.cat(trues), torch.cat(props_l)
    before = (prop_l - true_l).abs().mean()
    after = (out_l - true_l).abs().mean()
    assert after < 0.5 * before
    assert np.corrcoef(out_l.numpy(), true_l.numpy())[0, 1] > 0.8
    # a box without a point is returned as it came
    far = props[:1].clone()
    far[0, 0] = 200.0
    assert torch.equal(net.refine(pts.float(), far, torch.zeros(1, dtype=torch.long),
                                  torch.zeros(1, 3))[0], far)


def test_the_iou_score_ranks_the_boxes_that_fit_first_and_empty_boxes_last():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    cfg = RefinerConfig(enabled=True, points=64, channels=32, proposals=2, iou_score=True)
    net = BoxRefiner(cfg, num_classes=1)
    prior = np.array([[4.0, 1.85, 1.6]])
    log_prior = torch.as_tensor(np.log(prior), dtype=torch.float32)

    def scene(r):
        pts, boxes = _surface_scene(r)
        ground = np.column_stack([r.uniform(0, 40, 1500), r.uniform(-12, 12, 1500),
                                  r.uniform(-1.5, -1.4, 1500)])
        return torch.cat([pts.float(), torch.as_tensor(ground, dtype=torch.float32)]), boxes

    _fit(net, scene, prior, rng)
    test = np.random.default_rng(7)
    q_obj, iou_obj, q_bg = [], [], []
    for _ in range(5):
        pts, boxes = scene(test)
        props, idx = jitter_proposals(boxes, np.zeros(8, np.int64), prior, 4, test)
        props[:, :2] += test.normal(0, 0.4, (len(props), 2))  # some far off, some close
        ref, q = net.refine(pts, torch.as_tensor(props, dtype=torch.float32),
                            torch.zeros(len(props), dtype=torch.long), log_prior)
        q_obj.append(q.numpy())
        iou_obj.append(iou_pairs(ref.double().numpy(), boxes[idx], "3d"))
        bg, c = background_proposals(pts.numpy(), boxes, np.zeros(8, np.int64), prior, 40, test)
        assert len(bg) >= 5 and iou_bev(bg, boxes).max() == 0
        q_bg.append(net.refine(pts, torch.as_tensor(bg, dtype=torch.float32),
                               torch.as_tensor(c), log_prior)[1].numpy())
    q_obj, iou_obj, q_bg = map(np.concatenate, (q_obj, iou_obj, q_bg))
    assert np.corrcoef(q_obj, iou_obj)[0, 1] > 0.4  # the better fit scores higher (0.59)
    assert q_bg.mean() < 0.3 * q_obj.mean()  # no object: a low score
    assert ((q_obj >= 0) & (q_obj <= 1)).all()


@pytest.fixture(scope="module")
def samples():
    return make_samples(8)


def test_two_stage_training_and_a_refiner_added_to_a_trained_model(tmp_path, samples):
    cfg = tiny_config("center", epochs=1)
    two = replace(cfg, detector=replace(cfg.detector, refiner=RefinerConfig(enabled=True, points=32,
                                                                          channels=16)))
    run = train_detector(samples, two, tmp_path / "two", progress=False)
    hist = load_checkpoint(run)["history"][0]
    assert {"heatmap", "refine", "total"} <= set(hist) and hist["refine"] > 0
    det = load_detector(run, device="cpu")
    assert det.model.refiner is not None
    out = det.detect([samples[0][0]])
    assert len(out) == 1 and np.isfinite(out[0].boxes).all()
    # a center_only class keeps the first stage's size, heading and score (the untrained tiny
    # model detects only cyclists here, so they stand in for the pedestrians of the default)
    first = load_detector(run, device="cpu")
    first.model.refiner = None
    one_stage = first.detect([samples[0][0]])[0]
    cyc = out[0].classes == "Cyclist"
    assert (one_stage.classes == out[0].classes).all() and cyc.any()
    assert not np.allclose(out[0].boxes[cyc, 3:6], one_stage.boxes[cyc, 3:6], atol=1e-4)
    det.model.cfg = replace(det.model.cfg, refiner=replace(det.model.cfg.refiner,
                                                           center_only=("Cyclist",)))
    moved = det.detect([samples[0][0]])[0]
    assert np.allclose(moved.boxes[cyc, 3:], one_stage.boxes[cyc, 3:], atol=1e-6)
    assert np.allclose(moved.boxes[cyc, :3], out[0].boxes[cyc, :3], atol=1e-6)
    assert np.allclose(moved.scores, one_stage.scores)
    # a one-stage model gains a second stage; the frozen first stage keeps its weights exactly
    one = train_detector(samples, cfg, tmp_path / "one", progress=False)
    frozen = replace(two, frozen=("encoder", "backbone", "head"))
    added = train_detector(samples, frozen, tmp_path / "added", progress=False, init_from=one)
    w0, w1 = load_checkpoint(one)["model"], load_checkpoint(added)["model"]
    assert all(torch.equal(w0[k], w1[k]) for k in w0)  # weights and batch-norm statistics
    assert torch.count_nonzero(w1["refiner.box_mlp.4.weight"]) > 0  # starts at zero: it trained
    assert set(load_checkpoint(added)["history"][0]) >= {"refine", "total"}
    assert "heatmap" not in load_checkpoint(added)["history"][0]  # the first stage did not run
    # a second stage gains the IoU score: its refiner weights carry over, the score starts fresh
    ref = replace(two.detector.refiner, iou_score=True)
    scored = train_detector(samples, replace(frozen, detector=replace(two.detector, refiner=ref)),
                            tmp_path / "scored", progress=False, init_from=run)
    w2 = load_checkpoint(scored)["model"]
    assert load_checkpoint(scored)["history"][0]["refine_score"] > 0  # logged apart from the boxes'
    assert any(k.startswith("refiner.iou_mlp.") for k in w2)
    assert all(torch.equal(w2[k], v) for k, v in load_checkpoint(run)["model"].items()
               if not k.startswith("refiner."))
    sdet, base = load_detector(scored, device="cpu"), load_detector(scored, device="cpu")
    base.model.refiner = None
    s, s0 = sdet.detect([samples[0][0]])[0].scores, base.detect([samples[0][0]])[0].scores
    assert len(s) and ((s >= 0) & (s <= 1)).all() and not np.allclose(s, s0)
    # a center_only class keeps the first stage's score (the IoU score is of a whole box)
    sdet.model.cfg = replace(sdet.model.cfg, refiner=replace(sdet.model.cfg.refiner,
                                                             center_only=("Cyclist",)))
    assert np.allclose(sdet.detect([samples[0][0]])[0].scores, s0)


def test_frozen_parts_are_checked(tmp_path, samples):
    cfg = tiny_config("center", epochs=1)
    with pytest.raises(ConfigError, match="unknown part"):
        train_detector(samples, replace(cfg, frozen=("neck",)), tmp_path / "a", progress=False)
    with pytest.raises(ConfigError, match="needs --init-from"):
        train_detector(samples, replace(cfg, frozen=("head",)), tmp_path / "b", progress=False)
    one = train_detector(samples, cfg, tmp_path / "one", progress=False)
    with pytest.raises(ConfigError, match="no second stage"):
        train_detector(samples, replace(cfg, frozen=("encoder", "backbone", "head")),
                       tmp_path / "c", progress=False, init_from=one)


def test_a_frozen_first_stage_trains_over_batches_without_a_box(tmp_path, samples):
    """With only the second stage training, a batch with no box has no loss to step on; it is
    passed over, not an error."""
    from fast3d.detection.config import AugmentConfig
    from fast3d.records import Boxes
    cfg = replace(tiny_config("center", epochs=1), augment=AugmentConfig(sample_counts=(0, 0, 0)))
    one = train_detector(samples, cfg, tmp_path / "one", progress=False)
    sparse = [(f, b if i == 0 else Boxes.empty()) for i, (f, b) in enumerate(samples)]
    two = replace(cfg, frozen=("encoder", "backbone", "head"),
                  detector=replace(cfg.detector, refiner=RefinerConfig(enabled=True, points=16,
                                                                       channels=8)))
    run = train_detector(sparse, two, tmp_path / "two", progress=False, init_from=one)
    assert load_checkpoint(run)["history"][0]["refine"] >= 0


def test_refiner_epochs_train_the_second_stage_alone_after_the_joint_ones(tmp_path, samples,
                                                                          monkeypatch):
    """``refiner_epochs``: after the joint epochs the first stage stays exactly as they left it
    and only the second stage trains, on its own optimiser; a run killed on either side of the
    switch resumes to the same weights as a straight one."""
    import fast3d.detection.train as train_mod
    ref = RefinerConfig(enabled=True, points=16, channels=8)
    joint = tiny_config("center", epochs=1)
    joint = replace(joint, detector=replace(joint.detector, refiner=ref))
    both = replace(joint, refiner_epochs=2, refiner_lr=5e-3)
    a = train_detector(samples, joint, tmp_path / "joint", progress=False)
    b = train_detector(samples, both, tmp_path / "both", progress=False)
    wa, wb = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    first = [k for k in wa if not k.startswith("refiner.")]
    assert first and all(torch.equal(wa[k], wb[k]) for k in first)  # incl. batch-norm statistics
    assert not all(torch.equal(wa[k], wb[k]) for k in wa if k.startswith("refiner."))
    hist = load_checkpoint(b)["history"]
    assert len(hist) == 3 and "heatmap" in hist[0] and "second_stage_only" not in hist[0]
    assert all(h.get("second_stage_only") and "heatmap" not in h for h in hist[1:])
    # killed after the last joint epoch, then after the first second-stage one, resumed each time
    real, saves = train_mod.save_checkpoint, []

    def save_then_die(run_dir, state):
        real(run_dir, state)
        saves.append(state["epoch"])
        if state["epoch"] < 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "save_checkpoint", save_then_die)
    for _ in range(2):
        with pytest.raises(KeyboardInterrupt):
            train_detector(samples, both, tmp_path / "killed", progress=False)
    train_detector(samples, both, tmp_path / "killed", progress=False)
    assert saves == [1, 2, 3]
    wk = load_checkpoint(tmp_path / "killed")["model"]
    assert all(torch.equal(wb[k], wk[k]) for k in wb)
    # without a second stage there is nothing for the extra epochs to train
    with pytest.raises(ConfigError, match="refiner_epochs"):
        train_detector(samples, replace(tiny_config("center", epochs=1), refiner_epochs=1),
                       tmp_path / "none", progress=False)
    # nothing to train, or a second stage over a first stage that would stay random
    for bad, match in (((0, 0), ">= 1 in all"), ((1, -1), ">= 0 each"), ((0, 2), "needs --init-from")):
        with pytest.raises(ConfigError, match=match):
            train_detector(samples, replace(both, epochs=bad[0], refiner_epochs=bad[1]),
                           tmp_path / "bad", progress=False)
