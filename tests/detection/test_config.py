"""Config presets, YAML round trip and bad input."""

from dataclasses import replace

import pytest
import yaml

from fast3d.detection import PRESETS, TrainConfig, load_config, save_config
from fast3d.detection.config import config_from_dict, config_to_dict
from fast3d.errors import ConfigError


def test_presets_have_paper_fov_values():
    for name, cfg in PRESETS.items():
        assert cfg.detector.grid.train_fov_deg == 45.0  # Sec. 4.1
        assert cfg.detector.grid.detect_fov_deg == 60.0  # Sec. 4.1
        ny, nx = cfg.detector.grid.shape
        assert ny > 0 and nx > 0, name


def test_the_full_preset_has_the_second_stage():
    ref = PRESETS["full"].detector.refiner
    assert ref.enabled and ref.iou_score and ref.center_only == ("Pedestrian",)
    assert PRESETS["full"].refiner_epochs > 0 and PRESETS["quick"].refiner_epochs == 0
    quick = PRESETS["quick"].detector.refiner
    assert quick.enabled and not quick.iou_score
    with pytest.raises(ConfigError, match="refiner.center_only: unknown class.*Pedestrain"):
        replace(PRESETS["full"].detector, refiner=replace(ref, center_only=("Pedestrain",)))


def test_yaml_round_trip(tmp_path):
    cfg = PRESETS["full"]
    path = save_config(cfg, tmp_path / "c.yaml")
    again = load_config(path)
    assert again == cfg
    assert config_to_dict(again) == config_to_dict(cfg)


def test_partial_yaml_overrides_preset(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"preset": "quick", "epochs": 3,
                                 "detector": {"head": "anchor", "grid": {"pillar_size": 0.32}}}))
    cfg = load_config(p)
    assert cfg.epochs == 3 and cfg.detector.head == "anchor"
    assert cfg.detector.grid.pillar_size == 0.32
    assert cfg.detector.grid.x_range == PRESETS["quick"].detector.grid.x_range


@pytest.mark.parametrize("data, match", [
    ({"epochs": "many"}, "expected int"),
    ({"detector": {"head": "yolo"}}, "not one of"),
    ({"detector": {"colour": 1}}, "unknown DetectorConfig keys"),
    ({"preset": "huge"}, "unknown preset"),
])
def test_bad_yaml(tmp_path, data, match):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=match):
        load_config(p)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="neither a preset"):
        load_config(tmp_path / "nope.yaml")


def test_from_dict_tuple_of_tuples():
    d = config_to_dict(TrainConfig())
    d["detector"]["anchor_sizes"] = [[4, 2, 1.5], [0.8, 0.6, 1.7], [1.8, 0.6, 1.7]]
    cfg = config_from_dict(TrainConfig, d)
    assert cfg.detector.anchor_sizes[0] == (4.0, 2.0, 1.5)
