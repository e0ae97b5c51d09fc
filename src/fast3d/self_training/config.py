"""Configuration of self-training (Sec. 3.4) and of the main job ``fast3d run`` (Sec. 4).

Frozen dataclasses with a docstring and a unit for every field; presets are Python objects in
:data:`PRESETS`:

- ``quick``: the README's main command. Source only, FAST3D and fully supervised (the rows of
  Table 1) with one detector on a few short simulated sequences; sized for <= 15 min on 2 cores.
- ``full``: the benchmark. Both built-in detectors, more and longer sequences, every baseline
  (naive self-training, Kalman tracker, SN), every FAST3D ablation, and two variants beside the
  paper's FAST3D, not in the paper: FAST3D with x-y TTA for pedestrians
  (:data:`FAST3D_XY_PEDESTRIANS`) and with the tightest TTA merge (:data:`FAST3D_TIGHTEST`).

:func:`config_to_dict` / :func:`config_from_dict` round-trip a :class:`RunConfig` through YAML
(``config.yaml`` in the run folder).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from ..config_io import config_from_dict, config_to_dict  # noqa: F401  (re-exported)
from ..errors import ConfigError
from ..pseudo_labeling.pipeline import PseudoLabelConfig
from ..records import check_class_names

LabelSource = Literal["fast3d", "naive", "kalman"]
FlowName = Literal["icp", "nn", "zero"]


@dataclass(frozen=True)
class SimulationConfig:
    """The embedded benchmark: simulated source (KITTI-like) and target (Waymo-like) sequences."""

    source_preset: str = "kitti-like"
    """simulator preset of the source domain (KITTI, Sec. 4.1)"""
    target_preset: str = "waymo-like"
    """simulator preset of the target domain (Waymo Open Dataset, Sec. 4.1)"""
    source_train_sequences: int = 4
    """source sequences the source model trains on (count)"""
    source_val_sequences: int = 1
    """source sequences for the in-domain sanity check of the source model (count; 0 = none)"""
    target_train_sequences: int = 4
    """unlabelled target sequences for pseudo-labelling (count; the paper: 200 WOD train, Sec. 4.1)"""
    target_val_sequences: int = 2
    """held-out target sequences for testing (count; the paper: 20 WOD val, Sec. 4.1)"""
    frames: int = 20
    """frames per sequence (count, 10 Hz)"""
    source_frames: int | None = None
    """frames per *source* sequence (count, 10 Hz); ``None``: ``frames``. The source model needs
    varied scenes more than long ones (consecutive frames are nearly the same scene), the
    target sequences need length for tracking (Sec. 3.2)"""
    seed: int = 0
    """seed of the simulation (each split adds its own offset)"""


@dataclass(frozen=True)
class SelfTrainingConfig:
    """The self-training cycles (Sec. 3.4, Sec. 4.1 "Implementation details")."""

    epochs_per_cycle: int = 4
    """epochs of re-training per cycle (4, Sec. 4.1)"""
    lr: float = 1e-3
    """peak learning rate of re-training (unitless; the detection package's AdamW with a
    one-cycle schedule, as every training here). Not the paper's: it re-trains with Adam at 3e-4
    (Sec. 4.1) on 200 Waymo sequences (~40k frames, so four epochs are thousands of optimiser
    steps); a cycle over a few hundred frames is a few hundred steps, too few at 3e-4 even for
    perfect labels. Measured (``benchmarks/bench_retrain.py``, benchmarks/results/run.md,
    session 14: cycle 1 on the `full` preset's 480 target frames, center head, 4 epochs from the
    960-frame source model, AP_3D on the held-out sets 704 / 705), Vehicle @0.7 at 3e-4 -> 1e-3:
    target ground truth as labels 36.3 / 43.1 -> 48.0 / 55.1 (FS 56.0 / 64.5); FAST3D's labels
    32.1 / 39.7 -> 35.7 / 43.8; the Kalman baseline's 34.6 / 43.3 -> 37.1 / 44.4. FAST3D's
    Cyclist @0.5 (705) 55.8 -> 64.6, Pedestrian @0.5 48.5 / 43.3 -> 49.1 / 41.8. The whole run
    at 1e-3 (session 15, two cycles): FAST3D Vehicle @0.7 41.1 / 50.4, 73.1 / 77.2 % of the gap
    (at 3e-4: 56.8 / 59.9 %). The anchor head was not measured at 1e-3. ``3e-4``: the paper's
    value."""
    max_cycles: int = 3
    """most cycles (count); the paper converges after 2 (PointRCNN) or 3 (PV-RCNN), Sec. 4.1"""
    min_cycles: int = 1
    """cycles always trained before the convergence rule may stop (count)"""
    agreement_iou: float = 0.5
    """BEV IoU (unitless) at which two cycles' pseudo-labels count as the same object"""
    converged_agreement: float = 0.9
    """convergence rule (not in the paper, which says only "until convergence"): stop when the
    pseudo-labels of consecutive cycles agree with an F1 of at least this (unitless). It needs
    no target labels, which FAST3D may not use."""
    recalibrate: bool = True
    """refit each re-trained model's score calibration on the pseudo-labels it was trained on
    before its detections are thresholded for the next cycle (not in the paper; label-free, see
    :func:`fast3d.self_training.steps.self_calibrate`). Measured by
    ``benchmarks/bench_recalibration.py`` on the imported ``full`` source model's run
    (benchmarks/results/run.md), FAST3D's cycle-1 model on the target training frames, 0.8
    threshold: Vehicle recall 52.8 -> 57.4 % (loose IoU) and 36.5 -> 40.1 % (strict), Pedestrian
    11.6 -> 22.5 % (loose), at the same precision, against the inherited source calibration; for
    naive self-training, whose labels miss more objects, Vehicle recall falls (52.5 -> 39.3 %)
    and Pedestrian rises (17.3 -> 43.0 %). ``False``: keep the source model's calibration."""
    refit_size_prior: bool = True
    """re-train the center head with its per-class size prior (``DetectorConfig.anchor_sizes``,
    the reference its log sizes are regressed against) refitted to the class means of
    the pseudo-labels it trains on, instead of keeping the source labels' means (not in the paper;
    label-free, and what training on any new label set does; the weights still start from the
    current model). Adam moves a weight by about the learning rate per step, so 4 epochs at 3e-4
    over a few hundred frames cannot shift a log-size output by the source-to-target ratio
    (kitti-like vehicles 3.87 x 1.63 x 1.52 m, waymo-like 4.73 x 2.08 x 1.76 m): FAST3D's
    cycle-1 model stayed 0.15 m narrower than the target vehicles while its labels were 0.07 m
    narrower. Measured (benchmarks/results/run.md, session 13: session 12's cycle-1 labels, the
    same schedule, two seeds, paired, AP_3D on the two held-out target sets): Vehicle @0.7 +2.2
    to +4.3 in all four pairs (e.g. 28.8 -> 31.0, 36.6 -> 40.9), Pedestrian @0.5 -1.0 to +0.5,
    Cyclist @0.5 +0.8 / -2.3 (one set, 85 boxes). Over 480 frames (three times the steps) one
    training showed no difference (Vehicle @0.7 34.1 -> 33.5 and 40.3 -> 41.4). The anchor head
    keeps its anchors: its centre and height offsets are in units of the anchor sizes, so a refit
    would move what its weights decode (not measured).
    ``False``: the source model's prior in every cycle (what runs before session 13 did)."""
    label_stage: str = "completed"
    """pseudo-label stage FAST3D-style methods re-train on (the last, after backward completion;
    naive self-training always uses ``thresholded``)"""

    def __post_init__(self) -> None:
        if self.epochs_per_cycle < 1 or self.max_cycles < 1 or self.min_cycles < 1:
            raise ConfigError("self_training: epochs_per_cycle, max_cycles and min_cycles must be >= 1")
        if self.min_cycles > self.max_cycles:
            raise ConfigError("self_training: min_cycles must not exceed max_cycles")
        if not 0 < self.lr < 1:
            raise ConfigError(f"self_training.lr must be in (0, 1), got {self.lr}")
        stages = ("tracked", "filtered", "corrected", "recovered", "completed")
        if self.label_stage not in stages:
            raise ConfigError(f"self_training.label_stage must be one of {stages}, got {self.label_stage!r}")
        if not 0 < self.converged_agreement <= 1 or not 0 < self.agreement_iou < 1:
            raise ConfigError("self_training: converged_agreement in (0, 1], agreement_iou in (0, 1)")


@dataclass(frozen=True)
class MethodConfig:
    """One self-training method run in the harness: FAST3D, a baseline or an ablation."""

    name: str
    """row name in the report (e.g. ``FAST3D``, ``Naive ST``, ``FAST3D w/o TTA``)"""
    labels: LabelSource = "fast3d"
    """``fast3d``: flow tracker + refinement; ``naive``: thresholded detections only;
    ``kalman``: AB3DMOT-style Kalman tracker + the same refinement"""
    tta: bool = True
    """three-scale test-time augmentation (0.8, 1.0, 1.2; Sec. 3.1); off: one scale"""
    tta_vertical: bool = True
    """TTA scales the cloud's height too (the paper's uniform scaling, Sec. 3.1); ``False``: x
    and y only (:attr:`fast3d.detection.TTAConfig.vertical`, not in the paper; measured there:
    pedestrians gain, vehicles lose)"""
    tta_horizontal_classes: tuple[str, ...] = ()
    """classes whose TTA boxes come from the cloud scaled in x and y only, the others' from the
    uniform scaling (:attr:`fast3d.detection.TTAConfig.horizontal_classes`, not in the paper)"""
    tta_merge: Literal["nms", "tightest"] = "nms"
    """how the TTA passes' overlapping boxes are merged: ``nms``, the paper's score-ranked NMS
    (Sec. 3.1), or ``tightest`` (:attr:`fast3d.detection.TTAConfig.merge`, not in the paper)"""
    tta_cycles: Literal["first", "all"] = "first"
    """where TTA runs: ``first``: on the source model only, as Sec. 3.1 states ("we feed
    Phi_src with three scales") to overcome the source size bias; ``all``: in every cycle. With
    ``all``, measured (center head, imported ``full`` source model, benchmarks/results/run.md):
    the cycle-1 model's TTA boxes were already target-sized, the 1/0.8 back-scaled ones won the
    size correction, and box sizes inflated cycle over cycle (cycle 2: length +0.55 m, height
    +0.39 m; Vehicle AP_3D@0.7 23.2 -> 0.6)"""
    flow: FlowName = "icp"
    """scene-flow estimator (``zero``: no motion, the ablation of flow)"""
    recovery: bool = True
    """track recovery by flow consistency (Sec. 3.3)"""
    backward_completion: bool = True
    """backward completion of track tails (Sec. 3.3)"""
    smooth_window: float | None = None
    """seconds; this method's :attr:`fast3d.refinement.RefinementConfig.smooth_window` (each
    box's centre from a line fitted to its track's detections within +- this window; ``0``:
    off; not in the paper). ``None``: the run's ``pseudo_labeling.refinement.smooth_window``
    (off by default). Not a `full` preset row: measured (benchmarks/results/run.md, session 25)
    its labels gain, the re-trained models do not"""
    square_classes: tuple[str, ...] | None = None
    """classes whose corrected pseudo-label footprint is square, this method's
    :attr:`fast3d.refinement.RefinementConfig.square_classes` (not in the paper); ``None``: the
    run's ``pseudo_labeling.refinement.square_classes``"""
    epochs_per_cycle: int | None = None
    """epochs of re-training per cycle for this method (count); ``None``: the run's
    :attr:`SelfTrainingConfig.epochs_per_cycle` (default 4, Sec. 4.1). The paper's 4 epochs are
    passes over ~200 Waymo sequences; over the embedded benchmark's few target frames they are
    far fewer optimiser steps, which a row with more epochs measures"""
    max_cycles: int | None = None
    """most self-training cycles of this method (count); ``None``: the run's
    :attr:`SelfTrainingConfig.max_cycles`. Lets ablations stop after the cycle they are compared
    at (the run's ``min_cycles`` is capped at it)"""

    def __post_init__(self) -> None:
        for key in ("epochs_per_cycle", "max_cycles"):
            v = getattr(self, key)
            if v is not None and v < 1:
                raise ConfigError(f"methods[{self.name!r}].{key} must be >= 1 or null, got {v}")
        check_class_names(self.tta_horizontal_classes, f"methods[{self.name!r}].tta_horizontal_classes")
        if self.square_classes is not None:
            check_class_names(self.square_classes, f"methods[{self.name!r}].square_classes")
        if self.smooth_window is not None and not self.smooth_window >= 0:
            raise ConfigError(f"methods[{self.name!r}].smooth_window must be >= 0 seconds or "
                              f"null, got {self.smooth_window}")
        if self.tta_merge not in ("nms", "tightest"):
            raise ConfigError(f"methods[{self.name!r}].tta_merge must be 'nms' or 'tightest', "
                              f"got {self.tta_merge!r}")

    def loop_config(self, st: SelfTrainingConfig) -> SelfTrainingConfig:
        """The run's self-training settings with this method's own epochs per cycle and cycle
        limit applied (``None`` keeps the run's)."""
        if self.epochs_per_cycle is not None:
            st = replace(st, epochs_per_cycle=self.epochs_per_cycle)
        if self.max_cycles is not None:
            st = replace(st, max_cycles=self.max_cycles,
                         min_cycles=min(st.min_cycles, self.max_cycles))
        return st

    def pseudo_label_config(self, pl_cfg: PseudoLabelConfig) -> PseudoLabelConfig:
        """The run's :class:`fast3d.pseudo_labeling.PseudoLabelConfig` with this method's own
        smoothing window and square classes applied (``None`` keeps the run's)."""
        own = {k: v for k, v in (("smooth_window", self.smooth_window),
                                 ("square_classes", self.square_classes)) if v is not None}
        if not own:
            return pl_cfg
        return replace(pl_cfg, refinement=replace(pl_cfg.refinement, **own))


FAST3D = MethodConfig("FAST3D")
#: FAST3D with pedestrians' TTA boxes from the cloud scaled in x and y only (not in the paper;
#: :attr:`fast3d.detection.TTAConfig.horizontal_classes`): the embedded target's pedestrians are
#: wider than the source's but as tall, its vehicles larger in every dimension. A row of the
#: `full` preset beside the paper's FAST3D. Measured (benchmarks/results/run.md, sessions 21-22;
#: `full` source model, one cycle, held-out sets 704 / 705, AP_3D, paper's FAST3D -> this row),
#: training seed 0: Pedestrian @0.5 64.1 / 56.1 -> 67.6 / 59.2, Vehicle @0.7 71.1 / 68.3 ->
#: 70.5 / 67.7; seed 1: Pedestrian @0.5 64.5 / 55.0 -> 69.3 / 61.4, Vehicle @0.7 71.2 / 69.8 ->
#: 71.3 / 68.8
FAST3D_XY_PEDESTRIANS = MethodConfig("FAST3D horizontal TTA for pedestrians",
                                     tta_horizontal_classes=("Pedestrian",))
#: FAST3D with the TTA passes' overlapping boxes merged by the points they hold instead of by
#: score (not in the paper; :attr:`fast3d.detection.TTAConfig.merge`): each group keeps the
#: smallest of its boxes holding the most points. A row of the `full` preset beside the paper's
#: FAST3D. Measured (benchmarks/results/run.md, session 24; one cycle, seed 0, held-out sets 704
#: / 705, AP_3D, paper's FAST3D -> this row): center head Vehicle @0.7 71.1 / 68.3 -> 72.3 /
#: 70.5, Pedestrian @0.5 64.1 / 56.1 -> 65.0 / 59.6; anchor head Vehicle @0.7 63.2 / 63.1 ->
#: 65.1 / 64.2, Pedestrian @0.5 64.4 / 52.7 -> 64.0 / 55.3
FAST3D_TIGHTEST = MethodConfig("FAST3D tightest TTA merge", tta_merge="tightest")
BASELINES = (MethodConfig("Naive ST", labels="naive"),
             MethodConfig("Kalman tracker", labels="kalman"))
#: each ablation trains one cycle and is compared with FAST3D's first cycle: at the embedded
#: benchmark's scale FAST3D's second cycle adds nothing (held-out Vehicle AP_3D@0.7 71.2 / 68.3
#: after cycle 1, 70.6 / 66.5 after cycle 2; benchmarks/results/run.md, session 19), and one
#: cycle instead of up to three (the `full` preset's max_cycles) saves two re-trainings each
ABLATIONS = (MethodConfig("FAST3D w/o TTA", tta=False, max_cycles=1),
             MethodConfig("FAST3D w/o recovery", recovery=False, max_cycles=1),
             MethodConfig("FAST3D w/o backward completion", backward_completion=False, max_cycles=1),
             MethodConfig("FAST3D zero flow", flow="zero", max_cycles=1))


@dataclass(frozen=True)
class RunConfig:
    """The main job: simulate, train source, self-train, baselines, evaluate, report."""

    preset: str = "quick"
    """name of the preset this config started from"""
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    """the simulated source and target data"""
    detector_preset: str = "quick"
    """training preset of :mod:`fast3d.detection` for the source and FS models: a preset name
    (``quick``, ``full``) or a ``fast3d train --config`` YAML file (e.g. one that turns on the
    second stage, ``detector: {refiner: {enabled: true}}``); its head is replaced by each of
    ``detector_heads``"""
    detector_heads: tuple[str, ...] = ("center",)
    """built-in detectors run (``center``: CenterPoint-style, ``anchor``: PointPillars-style)"""
    source_epochs: int | None = None
    """epochs of source-only and SN training, and of FS training unless
    ``fully_supervised_epochs`` is set (count); ``None``: the detection preset's"""
    fully_supervised_epochs: int | None = None
    """epochs of FS training (count); ``None``: ``source_epochs``. The target training split is
    usually smaller than the source one, so the same epochs would give the upper bound fewer
    optimiser steps than the source model"""
    self_training: SelfTrainingConfig = field(default_factory=SelfTrainingConfig)
    """the self-training cycles"""
    methods: tuple[MethodConfig, ...] = (FAST3D,)
    """self-training methods; the first must be FAST3D (the row of Table 1)"""
    source_model: str | None = None
    """run folder of an already trained source-only model (``fast3d train`` on labelled source
    data) used instead of training one: copied into the run, its head must be the single entry
    of ``detector_heads``. Users bring their own source model this way (Sec. 3.1: the detector is
    not modified); ``None``: train it from the simulated source data"""
    fully_supervised_model: str | None = None
    """run folder of a model trained on labelled *target* data, copied in and evaluated as the
    FS bound instead of training one on the target training split (``None``: train it)"""
    fully_supervised: bool = True
    """train FS on the target training sequences' ground truth (upper bound, Sec. 4.1)"""
    statistical_normalization: bool = False
    """train SN: source labels resized to target mean sizes (weakly supervised, Sec. 4.1)"""
    statistical_normalization_model: str | None = None
    """run folder of an SN model trained outside the run (e.g. by ``benchmarks/bench_detection.py
    --models SN`` on a larger source split), copied in and evaluated as the SN row instead of
    training one on the run's source split (``None``: train it); needs
    ``statistical_normalization``"""
    pseudo_labeling: PseudoLabelConfig = field(default_factory=PseudoLabelConfig)
    """the pseudo-label pipeline of FAST3D and the Kalman baseline: the 0.8 confidence threshold
    (Sec. 3.1), the pseudo-labelling field of view, the tracker (Sec. 3.2) and the refinement
    (Sec. 3.3), every paper number a field there with the paper's value as default; e.g.
    ``pseudo_labeling: {score_threshold: 0.7, refinement: {size_top_k: 6}}``"""
    calibrate: bool = True
    """calibrate the source model's scores on the labelled source validation split before the
    0.8 threshold is applied (:mod:`fast3d.detection.calibration`: the built-in center head's raw
    heatmap scores put correct boxes near 0.6, so 0.8 kept almost nothing); re-trained models keep
    the source model's calibration (refitted label-free when ``self_training.recalibrate``).
    Needs ``source_val_sequences >= 1``."""
    eval_fov_deg: float = 45.0
    """half-angle of the evaluated front view, degrees (Sec. 4.1)"""
    bev_frames: int = 1
    """frames drawn in the BEV picture of pseudo-labels vs ground truth (count)"""
    device: str = "auto"
    """torch device for training and detection (``auto``: CUDA if present)"""
    workers: int = 0
    """processes for the stages that split into independent pieces, the simulation (sequences)
    and the scene flow (frames); each piece gives the same bytes whichever process makes it, so
    this, like ``device``, may differ on resume (``0``: one per CPU core this process may use).
    More than one starts worker processes (fork server or spawn), so a script that calls
    :func:`~fast3d.self_training.run.run_main` needs the usual ``if __name__ == "__main__":``
    guard, or ``workers: 1``"""
    seed: int = 0
    """seed of training and shuffling"""

    def __post_init__(self) -> None:
        if not self.methods or self.methods[0].labels != "fast3d" or self.methods[0].name != "FAST3D":
            raise ConfigError("run: methods must start with the FAST3D method")
        names = [m.name for m in self.methods]
        if len(set(names)) != len(names):
            raise ConfigError(f"run: method names must be unique, got {names}")
        if self.workers < 0:
            raise ConfigError(f"run: workers must be >= 0 (0: one per core), got {self.workers}")
        for h in self.detector_heads:
            if h not in ("center", "anchor"):
                raise ConfigError(f"run: unknown detector head {h!r} (center, anchor)")
        if not self.detector_heads:
            raise ConfigError("run: detector_heads must name at least one detector")
        imported = (self.source_model, self.fully_supervised_model,
                    self.statistical_normalization_model)
        if any(imported) and len(self.detector_heads) != 1:
            raise ConfigError("run: source_model / fully_supervised_model / "
                              "statistical_normalization_model need exactly one entry in "
                              "detector_heads")
        from ..detection.config import PRESETS as DETECTOR_PRESETS
        if self.detector_preset not in DETECTOR_PRESETS and not Path(self.detector_preset).is_file():
            raise ConfigError(f"run: detector_preset {self.detector_preset!r} is neither a "
                              f"detection preset ({sorted(DETECTOR_PRESETS)}) nor a YAML file")
        if self.statistical_normalization_model and not self.statistical_normalization:
            raise ConfigError("run: statistical_normalization_model needs "
                              "statistical_normalization: true")


def _quick() -> RunConfig:
    # sized for <= 15 min on 2 CPU cores (measured: benchmarks/results/run.md). The source
    # model sees 32 short source sequences (varied scenes, 2,560 frame-steps of the detection
    # `quick` preset), FAST3D pseudo-labels 4 x 20 unlabelled target frames for one cycle, and
    # FS gets 1,600 frame-steps on their ground truth
    # (one cycle: at this scale the second cycle lowered every class at both IoU sets in both
    # runs that trained it, sessions 21 and 27: Vehicle AP_3D@0.7 32.7 -> 31.7 and 33.5 -> 27.9,
    # Pedestrian @0.5 6.3 -> 0.2 and 12.3 -> 0.5, Cyclist @0.5 51.1 -> 0.0 and 50.3 -> 0.0; its
    # 80 target frames re-train a model that keeps two thirds of the labels, 839 -> 537. The
    # `full` preset's 480 frames keep the paper's 2-3 cycles, Sec. 4.1)
    sim = SimulationConfig(source_train_sequences=32, source_val_sequences=1,
                           target_train_sequences=4, target_val_sequences=2, frames=20,
                           source_frames=8)
    st = SelfTrainingConfig(max_cycles=1)
    return RunConfig(preset="quick", simulation=sim, detector_preset="quick", source_epochs=10,
                     fully_supervised_epochs=20, self_training=st, methods=(FAST3D,))


def _full() -> RunConfig:
    # the benchmark's splits (benchmarks/bench_detection.py SPLITS): 96 x 10 source frames for 8
    # epochs (twice the frames at the same optimiser steps raised kitti-like val AP_3D by about 8
    # points for vehicles and pedestrians against 48 x 10 for 16, benchmarks/results/
    # detection.md, session 11), FS 16 epochs over the 12 x 40 target training frames; 4 x 10
    # labelled source frames for the calibration, as the benchmark's kitti-like-calib
    sim = SimulationConfig(source_train_sequences=96, source_val_sequences=4,
                           target_train_sequences=12, target_val_sequences=4, frames=40,
                           source_frames=10)
    return RunConfig(preset="full", simulation=sim, detector_preset="full", source_epochs=8,
                     fully_supervised_epochs=16,
                     detector_heads=("center", "anchor"), self_training=SelfTrainingConfig(),
                     methods=(FAST3D, FAST3D_XY_PEDESTRIANS, FAST3D_TIGHTEST) + BASELINES
                     + ABLATIONS,
                     statistical_normalization=True)


#: preset name -> run config
PRESETS: dict[str, RunConfig] = {"quick": _quick(), "full": _full()}


def get_preset(name: str) -> RunConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown run preset {name!r}; known: {sorted(PRESETS)}")
    return PRESETS[name]


def with_overrides(cfg: RunConfig, **changes) -> RunConfig:
    """``cfg`` with top-level fields replaced (validated again)."""
    return replace(cfg, **changes)
