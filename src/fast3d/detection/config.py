"""Configuration of the built-in detectors and their training (Sec. 3.1, Sec. 4.1).

One frozen dataclass per component (nerfstudio style), nested into :class:`TrainConfig`, with
presets as Python objects in :data:`PRESETS`:

- ``quick``: trains a useful source model on the embedded data in minutes on 2 CPU cores
  (0.32 m pillars, small widths, few epochs);
- ``full``: the benchmark model (0.32 m pillars, wider backbone, more epochs).

A training run saves the *resolved* config (anchor sizes filled in from the training labels) as
YAML beside its checkpoint; :func:`config_to_dict` / :func:`config_from_dict` round-trip it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import yaml

from ..config_io import config_from_dict, config_to_dict, load_preset_file  # noqa: F401 (re-exported)
from ..errors import ConfigError
from ..records import CLASS_NAMES


@dataclass(frozen=True)
class GridConfig:
    """The pillar grid and the field of view seen by the detector (sensor frame)."""

    pillar_size: float = 0.4
    """edge of a square pillar, m (PointPillars uses 0.16; 0.32-0.4 m keeps a CPU fast)."""
    x_range: tuple[float, float] = (0.0, 70.4)
    """min/max x of the grid, m (front view: in front of the sensor)."""
    y_range: tuple[float, float] = (-40.0, 40.0)
    """min/max y of the grid, m."""
    z_range: tuple[float, float] = (-5.0, 3.0)
    """min/max z of points kept, m."""
    view: Literal["front", "360"] = "front"
    """``front``: points and labels restricted to a horizontal field of view; ``360``: all."""
    train_fov_deg: float = 45.0
    """half-angle of the training field of view, deg: source labels exist only in the camera
    field of view, about +-45 deg (Sec. 4.1)."""
    detect_fov_deg: float = 60.0
    """half-angle at detection, deg: pseudo-labelling runs at +-60 deg (Sec. 4.1)."""
    use_intensity: bool = False
    """feed the point column named ``intensity`` (zeros where a frame has none)."""
    height_feature: bool = False
    """decorate every point with its height above the local ground, ``z`` minus the lowest point
    within ``height_window`` m (one more input column; not in PointPillars). The sensor-frame
    ``z`` alone tells the network neither the ground under an object nor, across sensors, the
    mount height (KITTI-like 1.73 m, Waymo-like 2.2 m); the center head's ``z_reference`` is
    subtracted from the height *target*, but the network never saw it. Runs saved before this
    field read as ``False`` (the dataclass default); the presets turn it on. Measured (``quick``,
    8 epochs on 48 x 10 kitti-like frames, seeds 0 and 1, benchmarks/results/detection.md),
    mean AP_3D strict without -> with: kitti-like val Vehicle 21.0 -> 31.0, Pedestrian 24.6 ->
    21.1, Cyclist 86.1 -> 90.7; waymo-like val (source only) Vehicle 0.7 -> 2.0 (loose 30.9 ->
    31.6), Pedestrian 10.3 -> 8.9 (loose 62.0 -> 71.0)."""
    absolute_z: bool = True
    """feed the sensor-frame ``z`` of each point (PointPillars). ``False`` (with
    ``height_feature``) drops it, so that no input depends on the sensor's mount height.
    Measured as ``height_feature`` (same runs): no clear difference, kitti-like val Vehicle
    31.7, Pedestrian 23.3, Cyclist 83.7; waymo-like val Vehicle 2.1 (loose 35.3), Pedestrian
    8.6 (loose 67.4); kept ``True``, PointPillars' input plus one column."""
    height_window: float = 5.0
    """side of the square window whose lowest point is the ground of ``height_feature``, m (the
    center head's ``ground_window`` before session 6; the point feature keeps the minimum)."""

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)`` pillars."""
        return (round((self.y_range[1] - self.y_range[0]) / self.pillar_size),
                round((self.x_range[1] - self.x_range[0]) / self.pillar_size))


@dataclass(frozen=True)
class RefinerConfig:
    """The second, point-based stage (:mod:`fast3d.detection.box_refiner`): each first-stage box
    refined from the raw points around it, as the paper's two-stage detectors (PointRCNN,
    PV-RCNN, Sec. 4.1) do. Off in the dataclass (runs saved before it read as one-stage
    detectors) and in the ``quick`` preset; on, with its IoU score, in ``full``."""

    enabled: bool = False
    """refine every detection from its points (trained beside the first stage)."""
    points: int = 128
    """most points pooled per box (PointRCNN pools 512 from denser clouds)."""
    margin: float = 0.3
    """the box is enlarged by this much on every side before its points are pooled, m."""
    channels: int = 64
    """PointNet width (the box MLP is twice as wide)."""
    proposals: int = 2
    """jittered proposals per training box and frame."""
    weight: float = 1.0
    """weight of its loss in the training total."""
    iou_score: bool = False
    """also predict each refined box's 3-D IoU with its object (PV-RCNN's IoU-guided score:
    target (IoU - 0.25) / 0.5 clipped to [0, 1], trained on the jittered proposals and on as
    many object-free boxes placed on random points) and score a refined detection by the
    geometric mean of the first stage's score and that prediction, so that the boxes that fit
    rank first at the strict IoU."""
    classes: tuple[str, ...] = ("Vehicle", "Pedestrian", "Cyclist")
    """classes whose detections are refined (it trains on every class). Measured on the 960-frame
    source model, kitti-like val (session 16): Vehicle AP_3D@0.7 64.6 -> 77.7 (raw scores)."""
    center_only: tuple[str, ...] = ("Pedestrian",)
    """of ``classes``, those whose refinement moves only the box's centre (x, y, z) and keeps the
    first stage's size, heading and score. Measured on session 17's two-stage source model,
    kitti-like val, raw scores, Pedestrian AP_3D@0.5: first stage 48.5, whole box refined 27.5,
    centre only **69.9** (matched at IoU 0.5: 66.0 -> 79.1 %), size only 24.3: the refined
    pedestrian sizes are worse than the class mean (length error 0.231 against 0.215 m)."""


@dataclass(frozen=True)
class DetectorConfig:
    """Network and head of a built-in detector."""

    head: Literal["center", "anchor"] = "center"
    """``center``: anchor-free CenterPoint-style heatmaps; ``anchor``: PointPillars/SECOND-style
    per-class anchors."""
    grid: GridConfig = field(default_factory=GridConfig)
    """pillar grid and field of view."""
    classes: tuple[str, ...] = CLASS_NAMES
    """class names detected, in head channel order."""
    pillar_channels: int = 32
    """width of the learned per-point feature scattered into pillars."""
    layer_nums: tuple[int, ...] = (1, 2)
    """3x3 convolutions per backbone block (after its strided first one)."""
    layer_strides: tuple[int, ...] = (2, 2)
    """stride of each backbone block (relative to the previous block)."""
    layer_channels: tuple[int, ...] = (32, 64)
    """channels of each backbone block."""
    upsample_strides: tuple[int, ...] = (1, 2)
    """upsampling of each block's output to the head resolution (stride of block 1)."""
    upsample_channels: tuple[int, ...] = (32, 32)
    """channels of each upsampled block output (concatenated for the head)."""
    head_channels: int = 32
    """width of the shared head convolution and branches (center head)."""
    anchor_sizes: tuple[tuple[float, float, float], ...] | None = None
    """per-class anchor ``(l, w, h)``, m; ``None``: the source labels' mean sizes, filled in at
    training (the anchor design whose size bias test-time scaling overcomes, Sec. 3.1). The
    center head's :attr:`size_prior` uses the same means. No tensor depends on them, so a
    fine-tuning that leaves them ``None`` takes its own labels' means, which is what self-training
    does for the center head (``SelfTrainingConfig.refit_size_prior``); the anchor head's centre
    and height offsets are in units of its anchors, so there a refit also moves the decoded boxes."""
    anchor_z: tuple[float, ...] | None = None
    """per-class anchor centre height, m; ``None``: the source labels' mean."""
    anchor_ground: bool = False
    """anchor head with :attr:`z_reference`: every anchor stands on the local ground of its cell
    (centre at the head's ground map, per class as for the center head, plus half the anchor
    height) instead of at the fixed :attr:`anchor_z`, so the z residual is the object's height
    above its own ground (not in PointPillars, whose anchors sit at one height for the whole
    scene; sloped streets put simulated objects up to 1 m off it). Runs saved before this field
    read as ``False`` (the dataclass default) and decode as before; the presets turn it on."""
    pos_iou: tuple[float, ...] = (0.5, 0.35, 0.35)
    """per-class BEV IoU for a positive anchor. Lower than PointPillars' KITTI values (0.6, 0.5,
    0.5), which are meant for 0.16-0.32 m anchor spacing: on this head's 0.8 m output cells an
    object has few anchors near it and those values left ~1 positive anchor per object."""
    neg_iou: tuple[float, ...] = (0.35, 0.2, 0.2)
    """per-class BEV IoU below which an anchor is negative; lowered from PointPillars' (0.45,
    0.35, 0.35) with ``pos_iou`` for the same reason (0.8 m cells)."""
    regression_weight: float = 0.25
    """weight of the center head's L1 box regression against its heatmap loss (CenterPoint 0.25)."""
    yaw_encoding: Literal["double_angle", "sincos"] = "double_angle"
    """center head yaw coding. ``double_angle``: regress ``(sin 2yaw, cos 2yaw)`` (the box axis,
    mod pi) and classify the heading direction in 2 bins (cross entropy), so that nearly
    front/back-symmetric cars do not collapse the regression to the mean of yaw and yaw + pi;
    ``sincos``: CenterPoint's ``(sin yaw, cos yaw)`` alone. Measured (quick, kitti-like val):
    median Vehicle axis error 0.27 -> 0.06 rad, Vehicle AP_3D@0.5 30.0 -> 42-56."""
    direction_weight: float = 0.2
    """weight of the center head's heading-direction cross entropy (``double_angle`` only; as the
    anchor head's direction loss, PointPillars 0.2)."""
    regression_radius: int = 1
    """center head: regression targets are written in the ``(2r+1) x (2r+1)`` output cells
    around each centre cell (offset relative to each cell), so a heatmap peak one cell off still
    decodes to the same box; 0: the centre cell only (CenterPoint). Only 52 % of peaks land on
    the centre cell of 0.8 m; measured (quick, 2 seeds, kitti-like val, benchmarks/results/
    detection.md): no clear gain over 0 at this budget (Vehicle AP_3D@0.5 42.1/49.2 vs 56.4/49.1,
    Cyclist@0.25 48.6/31.9 vs 28.6/32.5), kept at 1 as the review asked."""
    size_prior: bool = True
    """center head: regress ``log(size / class mean size)`` (the labels' per-class means,
    :attr:`anchor_sizes`, filled in at training) instead of ``log(size)``, so that every class
    starts from its own mean size (not in CenterPoint, whose one regression branch serves all
    classes; runs saved before this field read as ``False``). Without it a model trained for
    minutes blends the classes' sizes. Measured (``quick``, 10 epochs on 32 x 8 kitti-like
    frames, kitti-like val 3 x 20, benchmarks/results/detection.md): matched vehicles' median
    length error -0.38 -> -0.06 m, share with 3-D IoU >= 0.7 28.5 -> 45.9 %; AP_3D strict
    Vehicle 11.2 -> 30.9, Pedestrian 8.5 -> 21.4, Cyclist 89.7 -> 89.4."""
    z_reference: bool = False
    """center head: regress the box centre height above the local ground (the lowest point within
    ``ground_window`` m) instead of in the sensor frame; robust to slopes and sensor heights."""
    ground_window: float = 5.0
    """side of the square window the local ground is taken from, m."""
    ground_method: Literal["min", "flat_mean"] = "min"
    """the local ground of ``z_reference`` and of ground-aligned GT sampling
    (:func:`~fast3d.detection.voxelize.ground_height_map`). ``min``: the lowest point within
    ``ground_window``; ``flat_mean``: the mean height of the flat pillars near the bottom of the
    window (``ground_flat``, ``ground_band``), the lowest point where there is none. Runs saved
    before this field read as ``min`` (the dataclass default); the presets use ``flat_mean``
    over 12 m. The lowest of hundreds of noisy returns lies below the ground, and a car hides the
    ground under and behind it, so the minimum scatters around the ground under an object. No
    model involved (``benchmarks/bench_ground_reference.py``, kitti-like val, 573 vehicles), the
    mean absolute deviation of the vehicles' box bottoms from the reference (its median offset
    removed): ``min`` 5 m 0.098 m (the ``full`` model's vehicle z error was 0.097 m), 12 m 0.063;
    ``flat_mean`` 5 m 0.102, 12 m 0.045 (waymo-like val: 0.105 -> 0.036). Pedestrians: 0.32-0.37 m
    with every reference, which was the simulator's flat sidewalk slabs on graded roads (fixed in
    session 8; now ``min`` 5 m 0.091, ``flat_mean`` 12 m 0.053); cyclists 0.002-0.009.
    Trained (``full``, 16 epochs, session 6, benchmarks/results/detection.md): the vehicles' z
    MAE 0.097 -> 0.072-0.077 m, kitti-like val Vehicle AP_3D@0.7 55.1 -> 59.3-64.0 (two
    trainings); for pedestrians see ``ground_min_classes``."""
    ground_min_classes: tuple[str, ...] = ()
    """classes whose local ground stays the lowest point within ``GridConfig.height_window`` (the
    point feature's ground) whatever ``ground_method`` says; the head then holds one ground map
    per class. Sessions 6-7 named ``Pedestrian`` in the presets: with ``flat_mean`` for every
    class the ``full`` model's pedestrian AP_3D@0.5 had fallen from 47.2 to 21.0 (z MAE 0.14 ->
    0.21 m). That was the simulator's sidewalks: flat slabs per block on graded roads, fixed in
    session 8. On the fixed world (kitti-like val, one `full` training each, 16 epochs,
    benchmarks/results/detection.md) ``("Pedestrian",)`` gave pedestrians 40.8 (z MAE 0.061 m)
    and ``()`` 47.7 (0.053 m). The presets now use ``()``, one ground map for all classes. One
    training each cannot separate 7 AP points from training noise (the vehicles' 59.3 against
    52.1 and the cyclists' 87.0 against 77.9 are noise: their ground is the same in both); the
    support is the error the change removes: no model involved, the box bottoms of pedestrians
    lie 0.053 m from the ``flat_mean`` ground and 0.091 m from the window minimum, and the
    trained pedestrians' share at IoU 0.5 with exact z was 74.5 % against 62.3 %."""
    ground_band: float = 0.2
    """``flat_mean``: a ground pillar's lowest point lies at most this far above the lowest point
    within ``ground_window`` of it, m (the sidewalk slabs are 0.15 m)."""
    ground_flat: float = 0.15
    """``flat_mean``: a ground pillar's points span at most this height, m (a car roof is flat
    too, but lies more than ``ground_band`` above the road)."""
    min_radius: int = 2
    """smallest heatmap Gaussian radius, output cells (CenterPoint)."""
    gaussian_overlap: float = 0.1
    """IoU the Gaussian radius is sized for (CenterPoint)."""
    score_threshold: float = 0.1
    """lowest score output, in [0, 1]."""
    pre_nms: int = 500
    """candidates per frame before NMS."""
    nms_iou: float = 0.1
    """per-class rotated BEV NMS IoU of one forward pass."""
    max_detections: int = 100
    """most boxes per frame."""
    refiner: RefinerConfig = field(default_factory=RefinerConfig)
    """the optional second stage that refines each box from its points."""

    def __post_init__(self) -> None:
        # a name that no detector class can match is a typo that would turn refinement off
        known = set(self.classes) | set(CLASS_NAMES)
        for key in ("classes", "center_only"):
            bad = sorted(set(getattr(self.refiner, key)) - known)
            if self.refiner.enabled and bad:
                raise ConfigError(f"detector.refiner.{key}: unknown class(es) {bad}; the "
                                  f"detector's classes are {list(self.classes)}")


@dataclass(frozen=True)
class AugmentConfig:
    """Training augmentations listed in Sec. 4.1 (world scaling, flipping, rotation, GT sampling)."""

    gt_sampling: bool = True
    """paste objects from a database built from the training labels (SECOND)."""
    sample_counts: tuple[int, ...] = (12, 8, 8)
    """objects per class a frame is filled up to by GT sampling."""
    min_points: int = 5
    """fewest points an object needs to enter the database."""
    ground_aligned: bool = True
    """move each pasted object vertically so it keeps its height above the local ground (the
    center head's, ``DetectorConfig.ground_method``) of the frame it came from. SECOND pastes at
    the original z; the kitti-like streets slope by up to 1 m, so pasted objects floated or were
    buried against the center head's local-ground height target (measured before: Pedestrian z
    error +0.26 m mean on kitti-like val, +0.10 m on the training frames themselves, strict AP
    7.8 at loose 84.8). ``False``: SECOND's paste at the original height."""
    flip: bool = True
    """random mirror about the x axis (y -> -y), probability 0.5."""
    rotation: float = math.pi / 4
    """max absolute random rotation about z, rad (OpenPCDet: pi/4)."""
    scale: tuple[float, float] = (0.95, 1.05)
    """range of the random world scaling factor (OpenPCDet)."""


@dataclass(frozen=True)
class TrainConfig:
    """A training run: detector, augmentations and optimiser."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    """the detector trained."""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    """training augmentations."""
    epochs: int = 6
    """passes over the training samples."""
    batch_size: int = 4
    """frames per optimiser step."""
    lr: float = 3e-3
    """peak Adam learning rate (one-cycle schedule)."""
    weight_decay: float = 1e-2
    """Adam(W) weight decay."""
    grad_clip: float = 10.0
    """gradient norm clip."""
    seed: int = 0
    """seed of initialisation, shuffling and augmentation."""
    frozen: tuple[str, ...] = ()
    """parts of the first stage (``encoder``, ``backbone``, ``head``) whose weights (and batch-norm
    statistics) stay as ``--init-from`` left them. All three: only the second stage
    (``detector.refiner``) trains, and the first stage's loss is not computed (adding a refiner
    to a trained one-stage model)."""
    refiner_epochs: int = 0
    """epochs of the second stage alone after the ``epochs`` joint ones: the first stage frozen
    as with ``frozen`` all three, a fresh optimiser and one-cycle schedule at ``refiner_lr``. The
    second stage learns more slowly than the first (its loss still falls when the joint schedule
    ends), and an epoch without the first stage costs about a fifth of a joint one (the
    ``full`` preset on 960 kitti-like frames, 2 threads: 57 against 300 s; measured in
    benchmarks/results/detection.md, session 18)."""
    refiner_lr: float = 2e-3
    """peak learning rate of the ``refiner_epochs`` (session 17's measured recipe)."""


def _quick() -> TrainConfig:
    # regression weight raised from CenterPoint's 0.25: in a few-epoch CPU run the heatmap loss
    # otherwise dominates and box heights stay at their mean (measured: 0.5 m z errors at 50 m)
    # (z_reference: measured on kitti-like val, Vehicle AP_3D@0.5 3.0 -> 24.1, Cyclist AP_3D@0.5
    # 14.8 -> 38.2, where sloped streets put objects up to 1 m above the training heights)
    # (grid and depth: the `full` preset's 0.32 m pillars and (2, 3) blocks at quick widths;
    # measured on 48 x 10 kitti-like frames, one unloaded thread, kitti-like val AP_3D strict /
    # loose: 0.4 m, (1, 2), 8 epochs, 417 s: Vehicle 10.3 / 75.3, Pedestrian 3.7 / 41.4, Cyclist
    # 43.1 / 74.4; this, 6 epochs, 512 s: 23.1 / 84.5, 10.0 / 56.6, 52.6 / 94.3; `full`, 5
    # epochs, 754 s: 25.7 / 82.9, 17.4 / 55.2, 68.1 / 95.4. benchmarks/results/detection.md)
    # (height_feature: see GridConfig; measured on this preset, session 5)
    # (ground_method / ground_window: see DetectorConfig)
    grid = GridConfig(pillar_size=0.32, x_range=(0.0, 69.12), y_range=(-39.68, 39.68),
                      height_feature=True)
    # (refiner: the second stage without its IoU score; the `quick` run with it, session 18,
    # idle 2 cores: Vehicle AP_3D@0.7 FAST3D 31.7 against FS 43.7, 72.3 % of the gap, in 13.2 min;
    # without it 19.2 / 31.4, 60.0 %, session 14 (12.1 min); benchmarks/results/run.md)
    return TrainConfig(detector=DetectorConfig(grid=grid, layer_nums=(2, 3), regression_weight=1.0,
                                               z_reference=True, ground_method="flat_mean",
                                               ground_window=12.0, anchor_ground=True,
                                               refiner=RefinerConfig(enabled=True)),
                       epochs=8)


def _full() -> TrainConfig:
    # KITTI-style 0.32 m pillars over 69.12 x 79.36 m; widths sized so that a benchmark run still
    # fits a 2-core CPU (PointPillars' own 64/128/256 widths need a GPU)
    grid = GridConfig(pillar_size=0.32, x_range=(0.0, 69.12), y_range=(-39.68, 39.68),
                      height_feature=True)
    # (refiner: the second stage, with its IoU score; measured on 960 kitti-like frames x 8
    # joint epochs, kitti-like val, raw scores, benchmarks/results/detection.md: Vehicle AP_3D@0.7
    # 73.2 (session 17) against 64.6 / 61.0 for two one-stage trainings (session 11). Session
    # 18: 6 `refiner_epochs` gave 75.0 / Pedestrian 54.7, 10 more of them 82.1 / 62.9)
    det = DetectorConfig(grid=grid, pillar_channels=48, layer_nums=(2, 3),
                         layer_channels=(48, 96), upsample_channels=(48, 48), head_channels=48,
                         regression_weight=1.0, z_reference=True, ground_method="flat_mean",
                         ground_window=12.0, anchor_ground=True,
                         refiner=RefinerConfig(enabled=True, iou_score=True))
    return TrainConfig(detector=det, epochs=8, batch_size=4, lr=3e-3, refiner_epochs=16)


#: preset name -> training config
PRESETS: dict[str, TrainConfig] = {"quick": _quick(), "full": _full()}


def with_head(cfg: TrainConfig, head: str) -> TrainConfig:
    """``cfg`` with its detector head replaced (``center`` or ``anchor``)."""
    return replace(cfg, detector=replace(cfg.detector, head=head))


def with_view(cfg: TrainConfig, view: str) -> TrainConfig:
    """``cfg`` in ``front`` view (x from 0) or ``360`` view (x range mirrored to ``-x_max..x_max``;
    same y range, pillar size and widths)."""
    grid = cfg.detector.grid
    x_max = grid.x_range[1]
    if view == "360":
        grid = replace(grid, view="360", x_range=(-x_max, x_max))
    elif view == "front":
        grid = replace(grid, view="front", x_range=(0.0, x_max))
    else:
        raise ConfigError(f"view must be 'front' or '360', got {view!r}")
    return replace(cfg, detector=replace(cfg.detector, grid=grid))


def save_config(cfg: TrainConfig, path: str | Path) -> Path:
    """Write ``cfg`` as YAML atomically."""
    from ..artifacts import atomic_write_text
    text = "# fast3d resolved training config (schema_version 1)\n" + \
        yaml.safe_dump({"schema_version": 1, **config_to_dict(cfg)}, sort_keys=False)
    return atomic_write_text(path, text)


def load_config(spec: str | Path) -> TrainConfig:
    """A preset name (``quick``/``full``) or a YAML file (partial files override ``quick``)."""
    if str(spec) in PRESETS:
        return PRESETS[str(spec)]
    return load_preset_file(spec, TrainConfig, PRESETS, "quick")
