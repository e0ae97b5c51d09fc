"""The report's notes on the run's settings (:func:`fast3d.self_training.summary.run_notes`)."""

from fast3d.self_training.config import FAST3D, MethodConfig, RunConfig, SelfTrainingConfig
from fast3d.self_training.summary import run_notes


def test_notes_name_the_cycles_and_per_method_settings():
    cfg = RunConfig(self_training=SelfTrainingConfig(max_cycles=1, min_cycles=1),
                    methods=(FAST3D, MethodConfig("FAST3D xy", tta_vertical=False, max_cycles=1),
                             MethodConfig("no TTA", tta=False, tta_vertical=False)))
    text = " ".join(run_notes(cfg, 60.0))
    assert "at most 1 cycle;" in text
    assert "Most cycles set per method: FAST3D xy: 1." in text
    assert "x and y only" in text and "FAST3D xy." in text  # the one-scale row is not named
    assert "no TTA" not in text.split("x and y only")[1]
    assert "x and y only" not in " ".join(run_notes(RunConfig(), 60.0))
    assert "at most 3 cycles;" in " ".join(run_notes(
        RunConfig(self_training=SelfTrainingConfig(max_cycles=3)), 60.0))


def test_notes_name_per_class_horizontal_tta():
    cfg = RunConfig(methods=(FAST3D, MethodConfig("ped xy", tta_horizontal_classes=("Pedestrian",))))
    assert "for some classes" in " ".join(run_notes(cfg, 1.0))
    assert "ped xy (Pedestrian)." in " ".join(run_notes(cfg, 1.0))


def test_notes_name_the_tightest_merge():
    cfg = RunConfig(methods=(FAST3D, MethodConfig("tight", tta_merge="tightest"),
                             MethodConfig("no tta", tta=False, tta_merge="tightest")))
    text = " ".join(run_notes(cfg, 1.0))
    assert "holding the most points" in text and text.count("tight") == 1  # not the no-TTA row
    assert "holding the most points" not in " ".join(run_notes(RunConfig(), 1.0))
