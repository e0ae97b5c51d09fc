"""The report's notes on the run's settings (:func:`fast3d.self_training.summary.run_notes`)."""

from fast3d.self_training.config import FAST3D, MethodConfig, RunConfig, SelfTrainingConfig
from fast3d.self_training.summary import run_notes


def test_notes_name_the_cycles_and_per_method_settings():
    cfg = RunConfig(self_training=SelfTrainingConfig(max_cycles=1, min_cycles=1),
                    methods=(FAST3D, MethodConfig("FAST3D xy", tta_vertical=False, max_cycles=1),
                             MethodConfig("no TTA", tta=False, tta_vertical=False)))
    text = " ".join(run_notes(cfg, 60.0))
    assert "one cycle (max_cycles 1;" in text and "agree at F1" not in text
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


def test_notes_name_square_footprints_and_dropped_duplicates():
    from dataclasses import replace

    from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig
    pl = PseudoLabelConfig()
    plain = " ".join(run_notes(RunConfig(), 1.0))  # the default: pedestrians, every row
    assert "square footprint" in plain and "Pedestrian, in every tracked row." in plain
    assert "larger box of another track" not in plain
    cfg = RunConfig(methods=(FAST3D, MethodConfig("sq", square_classes=("Pedestrian", "Cyclist")),
                             MethodConfig("off", square_classes=()),
                             MethodConfig("naive", labels="naive", square_classes=("Vehicle",))))
    text = " ".join(run_notes(cfg, 1.0))
    assert ": FAST3D (Pedestrian), sq (Pedestrian, Cyclist), off (none)." in text
    assert "naive (" not in text  # no tracks, no footprints
    paper = RunConfig(pseudo_labeling=replace(pl, refinement=replace(pl.refinement,
                                                                     square_classes=())))
    assert "square footprint" not in " ".join(run_notes(paper, 1.0))
    dedup = RunConfig(pseudo_labeling=replace(pl, refinement=replace(pl.refinement,
                                                                     duplicate_inside=0.5)))
    note = [n for n in run_notes(dedup, 1.0) if "larger box of another track" in n]
    assert len(note) == 1 and note[0].endswith(": FAST3D.")
