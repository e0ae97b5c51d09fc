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


def test_notes_name_smoothed_tracks():
    from dataclasses import replace

    from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig
    cfg = RunConfig(methods=(FAST3D, MethodConfig("smooth", smooth_window=0.5),
                             MethodConfig("naive", labels="naive", smooth_window=0.5)))
    text = " ".join(run_notes(cfg, 1.0))
    assert "time window" in text and "smooth (+-0.5 s)." in text  # naive has no tracks
    assert "time window" not in " ".join(run_notes(RunConfig(), 1.0))
    pl = PseudoLabelConfig()
    run_wide = RunConfig(pseudo_labeling=replace(pl, refinement=replace(pl.refinement, smooth_window=0.3)),
                         methods=(FAST3D, MethodConfig("off", smooth_window=0.0)))
    note = [n for n in run_notes(run_wide, 1.0) if "time window" in n]
    assert len(note) == 1 and note[0].endswith("FAST3D (+-0.3 s).") and "off" not in note[0]
