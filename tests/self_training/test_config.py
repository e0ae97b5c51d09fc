import pytest
import yaml

from fast3d.errors import ConfigError
from fast3d.self_training.config import (PRESETS, MethodConfig, RunConfig, SelfTrainingConfig,
                                         config_from_dict, config_to_dict, get_preset)


def test_paper_defaults():
    st = SelfTrainingConfig()
    assert st.epochs_per_cycle == 4  # Sec. 4.1
    assert st.lr == 1e-3  # the paper's 3e-4 is too few steps on a few hundred frames (config doc)
    assert st.max_cycles == 3


def test_presets_and_roundtrip():
    quick, full = get_preset("quick"), get_preset("full")
    assert [m.name for m in quick.methods] == ["FAST3D"]
    assert quick.fully_supervised and not quick.statistical_normalization
    assert {m.labels for m in full.methods} == {"fast3d", "naive", "kalman"}
    assert full.statistical_normalization and len(full.detector_heads) == 2
    # ablations stop after the cycle they are compared at; FAST3D and the baselines do not
    assert {m.name: m.max_cycles for m in full.methods if m.max_cycles} == {
        m.name: 1 for m in full.methods if m.name.startswith("FAST3D ") and m.tta_vertical
        and not m.tta_horizontal_classes and m.tta_merge == "nms"}
    # beside the paper's FAST3D, its variant with x-y TTA for pedestrians (not in the paper)
    assert [m.tta_horizontal_classes for m in full.methods[:2]] == [(), ("Pedestrian",)]
    # and its variant with the tightest TTA merge (not in the paper either)
    assert [m.tta_merge for m in full.methods[:3]] == ["nms", "nms", "tightest"]
    # track smoothing (not in the paper) is off in every row: its labels gain, its models do not
    assert all(m.smooth_window is None for m in full.methods)
    assert full.pseudo_labeling.refinement.smooth_window == 0.0
    for cfg in PRESETS.values():
        d = config_to_dict(cfg)
        back = config_from_dict(RunConfig, yaml.safe_load(yaml.safe_dump(d)))
        assert back == cfg


def test_bad_configs():
    with pytest.raises(ConfigError, match="unknown"):
        get_preset("huge")
    with pytest.raises(ConfigError, match="unknown RunConfig keys"):
        config_from_dict(RunConfig, {"bogus": 1})
    with pytest.raises(ConfigError, match="FAST3D"):
        RunConfig(methods=(MethodConfig("Naive ST", labels="naive"),))
    with pytest.raises(ConfigError):
        SelfTrainingConfig(min_cycles=3, max_cycles=2)
    with pytest.raises(ConfigError, match="workers must be >= 0"):
        RunConfig(workers=-1)
    with pytest.raises(ConfigError, match="not one of"):
        config_from_dict(RunConfig, {"methods": [{"name": "FAST3D", "flow": "magic"}]})
    with pytest.raises(ConfigError, match="label_stage"):
        SelfTrainingConfig(label_stage="raw")
    with pytest.raises(ConfigError, match="head"):
        RunConfig(detector_heads=("pointrcnn",))
    with pytest.raises(ConfigError, match="smooth_window"):
        MethodConfig("s", smooth_window=-0.5)
    with pytest.raises(ConfigError, match="square_classes"):
        MethodConfig("s", square_classes=("Pedestrians",))


def test_a_methods_smoothing_window_replaces_the_runs():
    from dataclasses import replace

    from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig
    pl = PseudoLabelConfig()
    assert MethodConfig("a").pseudo_label_config(pl) is pl  # None keeps the run's
    got = MethodConfig("b", smooth_window=0.5).pseudo_label_config(pl)
    assert got.refinement.smooth_window == 0.5 and got.refinement.size_top_k == pl.refinement.size_top_k
    run_on = replace(pl, refinement=replace(pl.refinement, smooth_window=0.3))
    assert MethodConfig("c", smooth_window=0.0).pseudo_label_config(run_on).refinement.smooth_window == 0.0


def test_a_methods_square_classes_replace_the_runs():
    from dataclasses import replace

    from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig
    pl = PseudoLabelConfig()
    got = MethodConfig("b", square_classes=("Pedestrian",), smooth_window=0.5).pseudo_label_config(pl)
    assert got.refinement.square_classes == ("Pedestrian",) and got.refinement.smooth_window == 0.5
    run_on = replace(pl, refinement=replace(pl.refinement, square_classes=("Pedestrian",)))
    assert MethodConfig("c").pseudo_label_config(run_on) is run_on  # None keeps the run's
    assert MethodConfig("d", square_classes=()).pseudo_label_config(run_on).refinement.square_classes == ()
    back = config_from_dict(MethodConfig, {"name": "e", "square_classes": ["Pedestrian"]})
    assert back.square_classes == ("Pedestrian",)


def test_partial_yaml_overrides_the_named_preset(tmp_path):
    from fast3d.config_io import load_preset_file
    path = tmp_path / "run.yaml"
    path.write_text("preset: full\nsimulation: {source_train_sequences: 3, source_frames: 5}\n"
                    "pseudo_labeling: {score_threshold: 0.7, refinement: {size_top_k: 6}}\n")
    cfg = load_preset_file(path, RunConfig, PRESETS, "quick")
    full = get_preset("full")
    assert cfg.preset == "full" and cfg.pseudo_labeling.score_threshold == 0.7
    assert cfg.pseudo_labeling.refinement.size_top_k == 6  # nested keys override one field
    assert cfg.pseudo_labeling.tracker == full.pseudo_labeling.tracker
    assert cfg.simulation.source_train_sequences == 3 and cfg.simulation.source_frames == 5
    assert cfg.simulation.target_train_sequences == full.simulation.target_train_sequences
    assert cfg.methods == full.methods
    path.write_text("simulation: {no_such_key: 1}\n")
    with pytest.raises(ConfigError, match="run.yaml.*no_such_key"):
        load_preset_file(path, RunConfig, PRESETS, "quick")
    path.write_text("preset: nope\n")
    with pytest.raises(ConfigError, match="unknown preset 'nope'"):
        load_preset_file(path, RunConfig, PRESETS, "quick")


def test_method_epochs_per_cycle():
    assert MethodConfig("FAST3D").epochs_per_cycle is None  # inherits SelfTrainingConfig's 4
    assert MethodConfig("FAST3D 12", epochs_per_cycle=12).epochs_per_cycle == 12
    with pytest.raises(ConfigError, match="epochs_per_cycle"):
        MethodConfig("FAST3D", epochs_per_cycle=0)
    cfg = config_from_dict(RunConfig, {"methods": [{"name": "FAST3D", "epochs_per_cycle": 8}]})
    assert cfg.methods[0].epochs_per_cycle == 8


def test_an_imported_sn_model_needs_sn_on():
    with pytest.raises(ConfigError, match="statistical_normalization: true"):
        RunConfig(statistical_normalization_model="/x")
    with pytest.raises(ConfigError, match="exactly one entry"):
        RunConfig(statistical_normalization=True, statistical_normalization_model="/x",
                  detector_heads=("center", "anchor"))


def test_detector_preset_is_a_preset_name_or_a_training_yaml(tmp_path):
    from fast3d.detection import load_config
    with pytest.raises(ConfigError, match="detector_preset 'huge'.*neither"):
        RunConfig(detector_preset="huge")
    path = tmp_path / "two_stage.yaml"
    path.write_text("preset: quick\ndetector: {refiner: {iou_score: true}}\n")
    cfg = RunConfig(detector_preset=str(path))  # accepted: the run trains with it
    assert load_config(cfg.detector_preset).detector.refiner.iou_score


def test_method_max_cycles_caps_the_loop():
    st = SelfTrainingConfig(max_cycles=3, min_cycles=2)
    assert MethodConfig("FAST3D").loop_config(st) is st  # inherits the run's cycles
    one = MethodConfig("FAST3D w/o TTA", tta=False, max_cycles=1).loop_config(st)
    assert (one.max_cycles, one.min_cycles) == (1, 1)  # min_cycles capped, so the config is valid
    assert one.epochs_per_cycle == st.epochs_per_cycle
    assert MethodConfig("FAST3D 12", epochs_per_cycle=12).loop_config(st).epochs_per_cycle == 12
    with pytest.raises(ConfigError, match="max_cycles"):
        MethodConfig("FAST3D", max_cycles=0)
    cfg = config_from_dict(RunConfig, {"methods": [{"name": "FAST3D"},
                                                   {"name": "no TTA", "tta": False, "max_cycles": 1}]})
    assert cfg.methods[1].max_cycles == 1


def test_method_tta_vertical_from_yaml():
    cfg = config_from_dict(RunConfig, {"methods": [{"name": "FAST3D"},
                                                   {"name": "FAST3D xy", "tta_vertical": False}]})
    assert cfg.methods[0].tta_vertical is True and cfg.methods[1].tta_vertical is False


def test_tta_stage_names():
    from fast3d.self_training.config import FAST3D
    from fast3d.self_training.run import _tta_kind
    assert _tta_kind(FAST3D) == "tta"
    assert _tta_kind(MethodConfig("a", tta=False)) == "1x"
    assert _tta_kind(MethodConfig("b", tta_vertical=False)) == "tta_xy"
    assert _tta_kind(MethodConfig("c", tta_horizontal_classes=("Pedestrian", "Cyclist"))) == \
        "tta_xy_cyclist_pedestrian"
    assert _tta_kind(MethodConfig("e", tta_merge="tightest")) == "tta_tightest"
    assert _tta_kind(MethodConfig("f", tta=False, tta_merge="tightest")) == "1x"
    from fast3d.self_training.run import _tta_args
    assert _tta_args(MethodConfig("e", tta_merge="tightest"))["merge"] == "tightest"
    with pytest.raises(ConfigError, match=r"methods\['g'\].tta_merge must be"):
        MethodConfig("g", tta_merge="wbf")
    with pytest.raises(ConfigError, match=r"methods\['d'\].tta_horizontal_classes: unknown classes \['Car'\]"):
        MethodConfig("d", tta_horizontal_classes=("Car",))
