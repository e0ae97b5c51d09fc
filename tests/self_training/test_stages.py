import json

import yaml

import pytest

from fast3d.errors import ConfigError, DataError
from fast3d.self_training import StageStore


def test_stage_runs_once_and_resumes(tmp_path):
    store = StageStore(tmp_path, log=[].append)
    calls = []

    def work(d):
        calls.append(d)
        (d / "out.txt").write_text("x")
        return {"ap": 0.5}

    assert store.run("train", work) == {"ap": 0.5}
    marker = json.loads((tmp_path / "train" / "done.json").read_text())
    assert marker["schema"] == "fast3d.stage" and marker["stage"] == "train"
    again = StageStore(tmp_path)
    assert again.run("train", work) == {"ap": 0.5}
    assert len(calls) == 1 and "train" in again.timings


def test_killed_stage_reruns(tmp_path):
    store = StageStore(tmp_path)

    def dies(d):
        (d / "partial").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        store.run("detect", dies)
    assert store.result("detect") is None
    assert store.run("detect", lambda d: {"ok": (d / "partial").exists()}) == {"ok": True}


def test_bad_marker_and_bad_result(tmp_path):
    store = StageStore(tmp_path)
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "done.json").write_text("{not json")
    with pytest.raises(DataError, match="done.json"):
        store.result("s")
    with pytest.raises(TypeError):
        store.run("t", lambda d: 3)


def test_config_guard(tmp_path):
    store = StageStore(tmp_path)
    store.check_config({"preset": "quick", "seed": 0})
    assert (tmp_path / "config.yaml").is_file()
    store.check_config({"preset": "quick", "seed": 0})
    with pytest.raises(ConfigError, match="seed"):
        store.check_config({"preset": "quick", "seed": 1})
    store.check_config({"preset": "quick", "seed": 1}, ignore=("seed",))


def test_config_extension(tmp_path):
    store = StageStore(tmp_path)
    grow = {"methods": lambda old, new: set(old) <= set(new)}
    assert store.check_config({"seed": 0, "methods": ["a"], "device": "cpu"}) == []
    # a run may be extended by a key whose rule accepts the change; the file takes the new value
    assert store.check_config({"seed": 0, "methods": ["a", "b"], "device": "cuda"},
                              ignore=("device",), extends=grow) == ["methods"]
    saved = yaml.safe_load((tmp_path / "config.yaml").read_text())
    assert saved["methods"] == ["a", "b"] and saved["device"] == "cpu"
    assert store.check_config({"seed": 0, "methods": ["a", "b"], "device": "cpu"}, extends=grow) == []
    with pytest.raises(ConfigError, match="methods"):  # dropping a method the rule refuses
        store.check_config({"seed": 0, "methods": ["b"], "device": "cpu"}, extends=grow)
    with pytest.raises(ConfigError, match="seed"):  # keys outside ``extends`` still refuse
        store.check_config({"seed": 1, "methods": ["a", "b"], "device": "cpu"}, extends=grow)


def test_methods_may_only_grow():
    from fast3d.self_training.config import BASELINES, FAST3D, config_to_dict
    from fast3d.self_training.run import EXTENDS
    one = [config_to_dict(FAST3D)]
    more = one + [config_to_dict(m) for m in BASELINES]
    assert EXTENDS["methods"](one, more)
    assert not EXTENDS["methods"](more, one)  # a method of the finished run was dropped
    changed = [dict(one[0], recovery=False)] + more[1:]
    assert not EXTENDS["methods"](more, changed)  # FAST3D's finished stages would be stale


def test_methods_of_an_older_run_folder_lack_settings_added_since():
    from fast3d.self_training.config import FAST3D, config_to_dict
    from fast3d.self_training.run import EXTENDS
    new = [config_to_dict(FAST3D)]
    old = [{k: v for k, v in new[0].items() if k != "epochs_per_cycle"}]  # written before it existed
    assert EXTENDS["methods"](old, new)  # None inherits the run's setting, as the old code did
    assert not EXTENDS["methods"](old, [dict(new[0], epochs_per_cycle=12)])  # a real change
    assert not EXTENDS["methods"](new, old)  # a setting the folder has is not dropped silently


def test_a_bool_setting_added_since_matches_its_default():
    from fast3d.self_training.config import FAST3D, config_to_dict
    from fast3d.self_training.run import EXTENDS
    new = [config_to_dict(FAST3D)]
    old = [{k: v for k, v in new[0].items()
            if k not in ("tta_vertical", "tta_horizontal_classes", "tta_merge")}]  # written before they existed
    assert new[0]["tta_vertical"] is True and EXTENDS["methods"](old, new)
    assert not EXTENDS["methods"](old, [dict(new[0], tta_vertical=False)])
    assert not EXTENDS["methods"](old, [dict(new[0], tta_horizontal_classes=["Pedestrian"])])
    assert not EXTENDS["methods"](old, [dict(new[0], tta_merge="tightest")])
    # before tta_cycles existed TTA ran in every cycle, which is not its default: refused
    older = [{k: v for k, v in old[0].items() if k != "tta_cycles"}]
    assert not EXTENDS["methods"](older, new)


def test_pseudo_label_settings_added_since_match_what_the_older_code_did():
    from dataclasses import replace

    from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig
    from fast3d.self_training.config import config_to_dict
    from fast3d.self_training.run import EXTENDS
    new = config_to_dict(PseudoLabelConfig())
    old = {**new, "refinement": {k: v for k, v in new["refinement"].items()
                                 if k not in ("smooth_window", "smooth_min_detections",
                                              "square_classes", "duplicate_inside")}}
    # a folder written before these existed made no square footprints: it extends only where
    # the new config pins that (square pedestrians are the default since session 26)
    assert not EXTENDS["pseudo_labeling"](old, new)
    pinned = {**new, "refinement": {**new["refinement"], "square_classes": []}}
    assert EXTENDS["pseudo_labeling"](old, pinned)  # smoothing and duplicate dropping were off
    pl = PseudoLabelConfig()
    on = config_to_dict(replace(pl, refinement=replace(pl.refinement, smooth_window=0.5)))
    on = {**on, "refinement": {**on["refinement"], "square_classes": []}}
    assert not EXTENDS["pseudo_labeling"](old, on)  # a real change: the labels would differ
    assert not EXTENDS["pseudo_labeling"](new, {**new, "score_threshold": 0.7})
    assert not EXTENDS["pseudo_labeling"]({**old, "refinement": None}, new)
    # and the method setting added since
    from fast3d.self_training.config import FAST3D
    m = config_to_dict(FAST3D)
    assert EXTENDS["methods"]([{k: v for k, v in m.items() if k != "smooth_window"}], [m])
    assert not EXTENDS["methods"]([{k: v for k, v in m.items() if k != "smooth_window"}],
                                  [dict(m, smooth_window=0.5)])
    older = {k: v for k, v in m.items() if k not in ("smooth_window", "square_classes")}
    assert EXTENDS["methods"]([older], [m])
    assert not EXTENDS["methods"]([older], [dict(m, square_classes=["Pedestrian"])])

