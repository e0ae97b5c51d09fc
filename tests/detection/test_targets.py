"""Heatmap and anchor targets, box coding, losses."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import tiny_config
from fast3d.detection.losses import center_focal_loss, sigmoid_focal_loss, sin_difference
from fast3d.detection.targets import (anchor_targets, center_targets, decode_boxes, encode_boxes,
                                      gaussian_radius, make_anchors, yaw_code, yaw_decode)
from fast3d.geometry import yaw_difference
from fast3d.detection.train import resolve_anchors
from fast3d.records import Boxes


def _cfg(head):
    return resolve_anchors(tiny_config(head).detector, [])


def test_gaussian_radius_grows_with_size_and_shrinks_with_overlap():
    r = gaussian_radius(np.array([2.0, 8.0]), np.array([2.0, 4.0]), 0.1)
    assert r[1] > r[0] > 0
    assert gaussian_radius(np.array([8.0]), np.array([4.0]), 0.7)[0] < r[1]


def test_center_targets_known_values():
    # 64 x 64 pillars of 0.4 m, output stride 2 -> 0.8 m cells; plain log sizes (the prior: below)
    cfg = replace(_cfg("center"), size_prior=False)
    b = Boxes(np.array([[4.2, -12.0, -1.0, 4.0, 1.8, 1.6, 0.5]]), np.array(["Vehicle"]))
    t = center_targets([b], cfg, (32, 32))
    hm = t["heatmap"][0]
    assert hm.shape == (3, 32, 32)
    iy, ix = 1, 5  # (-12 + 12.8) / 0.8 = 1.0, 4.2 / 0.8 = 5.25
    assert hm[0, iy, ix] == 1.0 and hm[0].max() == 1.0 and hm[1:].max() == 0
    assert t["index"][0, 0] == iy * 32 + ix and t["mask"][0].sum() == 9  # 3 x 3 cells
    np.testing.assert_allclose(t["target"][0, 0].numpy(),
                               [0.25, 0.0, -1.0, math.log(4), math.log(1.8), math.log(1.6),
                                math.sin(1.0), math.cos(1.0)], atol=1e-5)
    assert t["direction"][0, 0] == 0
    # a neighbour cell: offset relative to it, same box
    k = int((t["index"][0] == (iy + 1) * 32 + ix - 1).nonzero()[0, 0])
    np.testing.assert_allclose(t["target"][0, k, :2].numpy(), [1.25, -1.0], atol=1e-5)
    t0 = center_targets([b], replace(cfg, regression_radius=0, yaw_encoding="sincos"), (32, 32))
    assert t0["mask"][0].sum() == 1
    np.testing.assert_allclose(t0["target"][0, 0, 6:].numpy(), [math.sin(0.5), math.cos(0.5)],
                               atol=1e-6)


def test_yaw_code_round_trip_and_direction_bin():
    yaw = np.array([-math.pi, -3.0, -math.pi / 2, -0.4, 0.0, 0.4, math.pi / 2, 2.0, 3.1])
    for enc in ("double_angle", "sincos"):
        code, bins = yaw_code(yaw, enc)
        back = yaw_decode(torch.from_numpy(code), torch.from_numpy(bins), enc).numpy()
        np.testing.assert_allclose(yaw_difference(back, yaw), 0, atol=1e-9)
        assert (back >= -math.pi).all() and (back < math.pi).all()
    code, bins = yaw_code(np.array([0.3, 0.3 + math.pi, -0.3 - math.pi]), "double_angle")
    np.testing.assert_allclose(code[0], code[1], atol=1e-9)  # same axis ...
    assert bins.tolist() == [0, 1, 1]  # ... told apart by the direction bin


def test_center_targets_decode_to_the_boxes_from_every_cell():
    cfg = replace(_cfg("center"), size_prior=False)
    gt = np.array([[4.2, -12.0, -1.0, 4.0, 1.8, 1.6, 2.9], [14.0, 3.3, -0.5, 0.8, 0.6, 1.7, -2.0]])
    b = Boxes(gt, np.array(["Vehicle", "Pedestrian"]))
    t = center_targets([b], cfg, (32, 32))
    m = t["mask"][0]
    idx, tg, d = t["index"][0][m], t["target"][0][m], t["direction"][0][m]
    assert len(idx) == 18
    res = 0.8
    x = cfg.grid.x_range[0] + (idx % 32 + tg[:, 0]) * res
    y = cfg.grid.y_range[0] + (idx // 32 + tg[:, 1]) * res
    yaw = yaw_decode(tg[:, 6:].double(), d, cfg.yaw_encoding)
    boxes = torch.cat([x[:, None], y[:, None], tg[:, 2:3], tg[:, 3:6].exp(), yaw[:, None].float()], 1)
    want = np.repeat(gt, 9, 0)
    order = np.argsort(boxes[:, 0].numpy(), kind="stable")
    got = boxes.numpy()[order]
    want = want[np.argsort(want[:, 0], kind="stable")]
    np.testing.assert_allclose(got[:, :6], want[:, :6], atol=1e-4)
    np.testing.assert_allclose(yaw_difference(got[:, 6], want[:, 6]), 0, atol=1e-5)


def test_center_head_direction_loss_and_decode_shapes():
    from fast3d.detection.center_head import CenterHead
    cfg = _cfg("center")
    head = CenterHead(cfg, 16).eval()
    out = head(torch.zeros(2, 16, 32, 32))
    assert out["dir"].shape == (2, 2, 32, 32) and out["rot"].shape == (2, 2, 32, 32)
    b = Boxes(np.array([[4.2, -12.0, -1.0, 4.0, 1.8, 1.6, 0.5]]), np.array(["Vehicle"]))
    losses = head.loss(out, [b, Boxes(np.zeros((0, 7)), np.array([], dtype=str))])
    assert torch.isfinite(losses["total"]) and losses["direction"] > 0
    assert "dir" not in CenterHead(replace(cfg, yaw_encoding="sincos"), 16)(torch.zeros(1, 16, 8, 8))


def test_box_coding_round_trip():
    rng = np.random.default_rng(0)
    anchors = torch.tensor([[10, 2, -1, 3.9, 1.6, 1.56, 0.0]] * 5)
    gt = torch.tensor(np.column_stack([rng.uniform(8, 12, 5), rng.uniform(0, 4, 5),
                                       rng.uniform(-2, 0, 5), rng.uniform(3, 5, 5),
                                       rng.uniform(1, 2, 5), rng.uniform(1, 2, 5),
                                       rng.uniform(-1, 1, 5)]), dtype=torch.float32)
    torch.testing.assert_close(decode_boxes(encode_boxes(gt, anchors), anchors), gt)


def test_anchor_targets_match_and_direction():
    cfg = _cfg("anchor")
    anchors = make_anchors(cfg, (32, 32))
    assert anchors.shape == (3, 2, 32, 32, 7)
    size = cfg.anchor_sizes[0]
    # a box exactly at an anchor position (cell 10, 10, yaw pi/2 + pi: flips direction bin)
    x = 0.0 + 10.5 * 0.8
    y = -12.8 + 10.5 * 0.8
    b = Boxes(np.array([[x, y, cfg.anchor_z[0], *size, -math.pi / 2]]), np.array(["Vehicle"]))
    t = anchor_targets([b], cfg, anchors)
    lab = t["labels"][0]
    assert lab[0, 1, 10, 10] == 1 and lab[1:].max() <= 0  # other classes: negatives only
    # one cell (0.8 m) along the box's length: IoU 3.1 / 4.7 = 0.66 >= 0.6 -> positive;
    # one cell across it: IoU 0.8 / 2.4 = 0.33 < 0.45 -> negative
    assert lab[0, 1, 11, 10] == 1 and lab[0, 1, 9, 10] == 1 and lab[0, 1, 10, 11] == 0
    assert (lab == 1).sum() == 3
    assert t["direction"][0, 0, 1, 10, 10] == 1  # -pi/2 lies in the second bin
    torch.testing.assert_close(t["target"][0, 0, 1, 10, 10, :6], torch.zeros(6), atol=1e-5, rtol=0)


def test_losses_prefer_correct_predictions():
    hm = torch.zeros(1, 1, 5, 5)
    hm[0, 0, 2, 2] = 1.0
    good = torch.full_like(hm, -6.0)
    good[0, 0, 2, 2] = 6.0
    assert center_focal_loss(good, hm) < center_focal_loss(-good, hm)
    labels = torch.tensor([1.0, 0.0, -1.0])
    assert sigmoid_focal_loss(torch.tensor([5.0, -5.0, 9.0]), labels) < \
        sigmoid_focal_loss(torch.tensor([-5.0, 5.0, 9.0]), labels)
    p, t = sin_difference(torch.tensor([[0.0, 0.3]]), torch.tensor([[0.0, 0.3 + math.pi]]))
    torch.testing.assert_close(p[0, 1] - t[0, 1], torch.tensor(0.0), atol=1e-6, rtol=0)


def test_run_saved_before_the_yaw_axis_coding_reads_as_sincos(tmp_path):
    import yaml
    from fast3d.detection.checkpoint import read_run_config
    from fast3d.detection.config import PRESETS, config_to_dict
    data = config_to_dict(PRESETS["quick"])
    for k in ("yaw_encoding", "regression_radius", "direction_weight"):
        data["detector"].pop(k)
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(data))
    det = read_run_config(tmp_path).detector
    assert det.yaw_encoding == "sincos" and det.regression_radius == 0


def test_run_saved_before_the_size_prior_reads_without_it(tmp_path):
    import yaml
    from fast3d.detection.checkpoint import read_run_config
    from fast3d.detection.config import PRESETS, config_to_dict
    assert PRESETS["quick"].detector.size_prior and PRESETS["full"].detector.size_prior
    data = config_to_dict(PRESETS["quick"])
    data["detector"].pop("size_prior")
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(data))
    assert read_run_config(tmp_path).detector.size_prior is False
    data["detector"]["size_prior"] = True
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(data))
    assert read_run_config(tmp_path).detector.size_prior is True


def test_size_prior_codes_sizes_relative_to_the_class_mean():
    from fast3d.detection.center_head import CenterHead
    from fast3d.errors import ConfigError
    cfg = replace(_cfg("center"), size_prior=True)
    prior = np.array(cfg.anchor_sizes)
    b = Boxes(np.array([[4.2, -12.0, -1.0, 4.0, 1.8, 1.6, 0.5], [14.0, 3.3, -0.5, 0.8, 0.6, 1.7, 0]]),
              np.array(["Vehicle", "Pedestrian"]))
    t = center_targets([b], cfg, (32, 32))
    np.testing.assert_allclose(t["target"][0, 0, 3:6].numpy(), np.log([4.0, 1.8, 1.6] / prior[0]),
                               atol=1e-6)
    np.testing.assert_allclose(t["target"][0, 1, 3:6].numpy(), np.log([0.8, 0.6, 1.7] / prior[1]),
                               atol=1e-6)
    # a zero size output decodes to each class's own mean size
    head = CenterHead(cfg, 16).eval()
    out = {k: torch.zeros_like(v) for k, v in head(torch.zeros(1, 16, 32, 32)).items()}
    out["heatmap"] -= 10
    out["heatmap"][0, 0, 1, 5] = out["heatmap"][0, 1, 20, 17] = 5.0
    boxes, scores, cls = head.decode(out)[0]
    by_cls = {int(c): bx.numpy() for c, bx in zip(cls[scores > 0.5], boxes[scores > 0.5])}
    np.testing.assert_allclose(by_cls[0][3:6], prior[0], rtol=1e-6)
    np.testing.assert_allclose(by_cls[1][3:6], prior[1], rtol=1e-6)
    pb, ps, _ = CenterHead(replace(cfg, size_prior=False), 16).decode(out)[0]
    np.testing.assert_allclose(pb[ps > 0.5][:, 3:6].numpy(), 1.0)  # exp(0): no prior
    with pytest.raises(ConfigError, match="size_prior"):
        center_targets([b], replace(cfg, anchor_sizes=None), (32, 32))
