"""Configuration of the pseudo-label refinement (FAST3D, Sec. 3.3).

Every number of the paper is a field with the paper's value as default and its section; choices
the paper leaves open are marked "(not in the paper)".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..errors import ConfigError
from ..records import CLASS_NAMES
from ..tracking.config import TrackerConfig


@dataclass(frozen=True)
class RefinementConfig:
    """Track filtering, correction, recovery and backward completion (Sec. 3.3)."""

    # ---- filtering (Sec. 3.3, "Track Filtering and Correction")
    min_hit_ratio: float = 0.3
    """Tracks whose assigned detections / track length (frames) is below this are removed."""
    min_track_frames: int = 5
    """Tracks shorter than this many frames are removed (0.5 s at 10 Hz, Sec. 3.3)."""
    min_detection_points: int = 15
    """Tracks whose detections never exceed this many points are removed (Sec. 3.3)."""

    # ---- smoothing (not in the paper; :mod:`fast3d.refinement.smoothing`)
    smooth_window: float = 0.0
    """Seconds; each box's centre (x, y) becomes the value at its time of a line fitted to its
    track's detection centres within +- this window, before the tracks are filtered (``0``:
    off, the paper's refinement). The tracker's confidence-weighted state lags where a track's
    mean flow falls short of the object's motion (session 14, benchmarks/results/pseudo_labels.md);
    the fit to the detections does not. Measured (session 25, benchmarks/results/run.md,
    ``benchmarks/bench_smoothing.py``: the ``full`` preset's tightest-merge detections, ICP flow,
    12 x 40 target frames, strict IoU), final labels P / R:
    anchor head Vehicle 77.1 / 69.6 -> 79.4 / 71.8 (0.2 s), 79.6 / 71.7 (0.5 s), 79.8 / 71.9
    (0.8 s), 78.4 / 70.6 % (2 s), Pedestrian 72.2 / 57.4 -> 73.5 / 58.5 % (0.5 s), moving
    vehicles' share at IoU 0.7 71.1 -> 78.4 %; center head Vehicle 89.6 / 75.6 -> 93.3 / 78.6 %
    (moving 81.1 -> 91.5 %). The models re-trained on them (one cycle, held-out sets 704 / 705)
    did not gain: Vehicle AP_3D@0.7 anchor 65.1 / 64.2 -> 63.7 / 63.9, center 72.3 / 70.5 ->
    72.0 / 68.9, within one training's spread, so the default stays off."""
    smooth_min_detections: int = 3
    """A box moves only where its window holds at least this many of its track's detections
    (>= 2, a line; not in the paper)."""

    # ---- correction
    size_top_k: int = 3
    """The track's size is the mean size of its this many detections with the most points (3,
    Sec. 3.3). With three-scale TTA detections the boxes with the most points are often the ones
    found on the 0.8-scaled cloud and enlarged by 1 / 0.8, so the top three make vehicle boxes
    too tall. Measured (benchmarks/results/run.md, session 3; imported ``full`` source model,
    8 x 20 waymo-like frames): vehicle pseudo-label median height error +0.10 m with 3, +0.07 m
    with 6; strict P / R 61.4 / 52.2 -> 65.7 / 55.9 %; the cycle-1 model's Vehicle AP_3D@0.7
    23.2 / 27.1 -> 34.7 / 35.9 (two seeds), at similar AP_3D@0.5 and 4-6 points lower Cyclist@0.5.
    The paper's 3 stays the default; ``fast3d run`` takes ``pseudo_labeling: {refinement:
    {size_top_k: 6}}``. Tried and dropped (session 4, commit b068905): ranking by the points in
    a box of the track's median size instead of each detection's own box, which removes the
    preference for large boxes; it shrank the boxes (the large 0.8-scale boxes are the ones that
    undo the source size bias in length and width) and lowered vehicle pseudo-label strict
    P / R from 42.6 / 34.5 to 30.5 / 24.7 % (quick run, 4 x 20 frames)."""
    square_classes: tuple[str, ...] = ("Pedestrian",)
    """Classes whose corrected footprint is square, length and width both the mean of the
    track's corrected length and width (not in the paper; ``()``: the paper's sizes). A
    pedestrian's heading cannot be read from a few LiDAR points: the final pedestrian labels'
    box axis was off by a median 38 / 42 deg (center / anchor head), so a length and width
    fitted along it miss as often as they fit; a square footprint does not depend on it.
    Measured (session 26, benchmarks/results/run.md; the ``full`` preset's tightest-merge
    labels, 12 x 40 target frames): pedestrian labels P / R at IoU 0.5 75.0 / 52.3 -> 78.6 /
    54.8 % (center) and 72.2 / 57.4 -> 74.0 / 58.8 % (anchor); the models re-trained on them
    (one cycle, held-out sets 704 / 705, AP_3D Pedestrian @0.5) 65.0 / 59.6 -> 75.9 / 62.2
    (center) and 64.0 / 55.3 -> 73.3 / 59.3 (anchor), 87-97 % of the gap to FS. Chosen on the
    target training split's labels (weakly supervised, like the other settings measured
    there)."""
    height_all_classes: tuple[str, ...] = ("Pedestrian",)
    """Classes whose box height is the mean over all of a track's detections, its length and
    width staying those of its :attr:`size_top_k` with the most points (not in the paper;
    ``()``: the paper's rule for all three). A pedestrian's detections with the most points
    are mostly the ones found on the 0.8-scaled cloud and enlarged by 1 / 0.8 (three-scale
    TTA), which is right for the source model's too-narrow boxes but makes them too tall: the
    final pedestrian labels' median height error was +0.16 m (session-6 source model,
    tuning seed 12, 4 x 100 waymo-like frames, GT flow), +0.07 m with the mean of all (which
    also made them narrower: -0.12 -> -0.17 m, so only the height changes). Final pedestrian
    labels P / R at IoU 0.5, tuning seeds 11 / 12: 49.8 / 27.8 -> 54.7 / 30.6 and 65.2 / 38.6
    -> 67.1 / 39.7 %; all three sizes from all detections: 57.7 / 32.3 and 63.7 / 37.7 %.
    Where :attr:`height_from_points` measures a track (:attr:`height_classes`), the
    measurement replaces it, clipped to a relative change of at most :attr:`height_max_change`."""
    footprint_all_classes: tuple[str, ...] = ()
    """Classes whose box length and width, like the height of :attr:`height_all_classes`, are
    the mean over all of a track's detections instead of its :attr:`size_top_k` with the most
    points (not in the paper; ``()``: the paper's rule). Where the class is also in
    :attr:`square_classes`, the square's side is the mean of those. Off by default; measured
    in session 28 (``benchmarks/results/run.md``)."""
    static_speed: float = 0.8
    """m/s. A track whose detections move slower than this on average (first to last
    detection centre over the time between them) is static (the moving threshold of Sec. 3.2)."""
    static_max_spread: float = 1.0
    """m. A static track's detection centres must also all lie within this distance of their mean
    (not in the paper, which leaves "static" to the tracker's speed): the first-to-last speed alone
    calls a car that waits and then drives off, or comes back, static, and would move its driving
    boxes to the parked position."""
    static_classes: tuple[str, ...] = ("Vehicle",)
    """Classes whose static tracks get the mean position and heading ("static cars", Sec. 3.3);
    pedestrians standing still still move their limbs and sway."""

    heading_from_motion: bool = True
    """Turn a moving track's boxes by 180 deg when most of its moving frames point against its
    flow velocity (not in the paper: a flipped first detection otherwise stays flipped, as the
    tracker only accepts heading changes < 30 deg; IoU is blind to it, training is not)."""
    motion_heading_tolerance_deg: float | None = 30.0
    """With ``heading_from_motion``: a moving track of ``motion_heading_classes`` whose box axis
    differs from its flow direction by more than this (deg, modulo 180; the paper's 30 deg
    orientation gate) in most of its moving frames takes the flow direction as heading there
    (not in the paper: a first detection turned sideways otherwise keeps the whole track
    sideways, as the tracker only accepts heading changes < 30 deg; such a track misses every
    ground-truth box at IoU 0.5). ``None``: only the 180 deg turn. Measured (session 6,
    benchmarks/results/pseudo_labels.md, the session-5 source model's TTA detections, 4 x 100
    waymo-like frames, GT flow): final Vehicle labels at IoU 0.7 P / R 43.9 / 35.6 -> 46.0 /
    37.3 % (loose 92.3 / 75.0 -> 94.8 / 77.0); ICP flow 43.3 / 33.0 -> 45.5 / 34.7; on a
    ``fast3d run``'s 8 x 20 target frames (ICP) also Cyclist recall at IoU 0.5 50 -> 97.5 %."""
    motion_heading_classes: tuple[str, ...] = ("Vehicle", "Cyclist")
    """Classes ``motion_heading_tolerance_deg`` turns: the rigid, elongated ones (a pedestrian's
    box is nearly square and its flow is its limbs' as much as its course)."""
    height_from_points: bool = True
    """Set each track's height, and each box on its ground, from the points (not in the paper;
    :mod:`fast3d.refinement.height`): the height is the largest top-of-points above the
    surrounding ground over the track's boxes, the centre ``ground + h / 2``. The three-scale
    TTA's 1 / 0.8 back-scaled boxes make the corrected sizes too tall. Measured (session 6, a
    ``fast3d run``'s cycle-1 labels from the session-5 source model, 8 x 20 waymo-like frames, ICP
    flow): matched vehicle labels' height error median +0.164 -> +0.006 m (MAE 0.183 -> 0.093),
    centre height MAE 0.077 -> 0.059 m, share at 3-D IoU >= 0.7 64.1 -> 79.5 %; final vehicle
    labels P / R at IoU 0.7 61.7 / 51.9 -> 76.5 / 64.2 %; cyclists' height MAE 0.37 -> 0.015 m."""
    height_classes: tuple[str, ...] = ("Vehicle", "Cyclist", "Pedestrian")
    """Classes ``height_from_points`` measures. Pedestrians were left out until session 8: their
    height error grew (MAE 0.36 -> 0.55 m, session 6), because the simulator's sidewalks were
    one flat slab per block, which on the graded road left 40 % of the sidewalk pedestrians with
    their feet under the visible ground and 40 % on curbs over 0.3 m. With the sidewalks fixed
    (session 8, ``fast3d.simulator.world``) and that world's `full` source model, final
    pedestrian labels P / R at IoU 0.5 on the tuning seeds (4 x 100 waymo-like frames, GT flow)
    went from 73.5 / 35.7 to 79.3 / 38.5 % (seed 11) and from 74.2 / 40.0 to 83.2 / 44.8 % (seed
    12), and recovery's precision change from -1.6 / -4.0 to -0.3 / -1.1 points."""
    height_ground_margin: float = 4.0
    """Width of the ring around a box footprint whose lowest points are its ground, m (tried on
    the labels above: 1 / 2 / 4 / 6 / 8 m gave vehicle P / R at IoU 0.7 of 70.6 / 59.3, 73.1 /
    61.4, 76.5 / 64.2, 72.8 / 61.2, 68.9 / 57.9 %; without the step 61.7 / 51.9)."""
    pedestrian_ground_margin: float = 2.5
    """The ring width of :attr:`height_ground_margin` for pedestrians, m (not in the paper). A
    pedestrian on a sidewalk stands about 2.3 m from the curb, so a 4 m ring reaches onto the
    road, one curb lower, and the ground comes out below its feet: sidewalk pedestrians' ground
    truth boxes, raised 0.1 m, came out with median bottom errors of -0.077 / -0.025 / +0.001 m
    with 4 / 2.5 / 1.5 m (simulator seeds 3-6; 1.5 m measured 78 of 90 rows). Final pedestrian
    labels P / R at IoU 0.5, tuning seeds 11 / 12 (session 9's `full` source model, GT flow):
    4 m 75.8 / 44.1 and 79.0 / 47.3 %; 2.5 m 78.1 / 45.5 and 79.5 / 47.6; 1.5 m 77.6 / 45.3 and
    78.8 / 47.2 (benchmarks/results/pseudo_labels.md, session 9). Must exceed 0.2 m, where the
    ring starts (points nearer the footprint count as the object's)."""
    height_ground_band: float = 0.2
    """Ground points lie within this of the ring's 5th-percentile height, m (the sidewalk slabs
    are 0.15 m)."""
    height_min_points: int = 5
    """Fewest ground points in the ring and object points in the footprint a box needs."""
    height_max_change: float = 0.3
    """Largest relative change of a track's height (0.3: 1.5 m may become 1.05-1.95 m)."""
    height_max_gap: float = 0.6
    """The top of an object's points is the highest one reached from below without a vertical gap
    wider than this, m (beams 0.35 m apart at 65 m; a branch above a roof is farther)."""
    height_rank: int = 2
    """A track's height is the ``height_rank``-th largest of its boxes' measured heights (1: the
    largest; 2 ignores one box whose top caught something above the object)."""
    height_max_shift: float = 0.5
    """Largest move of a box bottom onto its measured ground, m; a box whose ground lies farther
    away keeps its bottom (a far car's road is often hidden)."""
    trim_empty_tails: bool = True
    """Drop a track's trailing boxes after its last detection that hold no object point (not
    ground, upper 70 % of the box: ``TrackSet.object_points``; not in the paper; see :func:`fast3d.refinement.correction.trim_empty_tails`)."""

    # ---- recovery by flow consistency
    recovery_min_detections: int = 2
    """Removed tracks need at least this many detections, not all overlapping (Sec. 3.3)."""
    recovery_iou: float = 0.3
    """Minimum IoU of the flow-propagated first detection with the later detections (Sec. 3.3)."""
    recovery_match_fraction: float = 1.0
    """Fraction of the track's later detections the propagated box must reach with
    :attr:`recovery_iou` (not in the paper, which says "the other detections": all of them)."""
    recovery_tail: Literal["keep", "motion", "cut"] = "motion"
    """What a recovered track keeps after its last detection, a span the flow-consistency test
    never checked: ``"keep"`` all (the paper), ``"motion"`` the rows up to the first whose flow
    velocity disagrees with the velocity of the track's last detections (the tolerances of
    :attr:`backward_motion_check`) or whose box holds no object point, ``"cut"`` none (not in
    the paper; see :func:`fast3d.refinement.recovery.trim_recovered_tails`: on simulated tuning
    sequences the recovered pedestrian boxes that missed were mostly 10-54-frame tails that
    stayed behind or slid along a structure)."""
    recovery_anchor: Literal["tracker", "detections"] = "detections"
    """Where a recovered track's boxes are placed: ``"tracker"`` the tracker's states (the
    paper), ``"detections"`` the first detection's flow-propagated trajectory (the one the
    recovery test checked) shifted by its mean offset from the track's detections (not in the
    paper: a recovered track has few detections, and the tracker's states up to the second one
    carry all of the first one's error; on the simulated benchmark recovered pedestrian tracks
    whose first detection was 0.3 m off missed IoU 0.5 for tens of frames). Tuned on seeds
    11-14 with one offset per track: the worst pedestrian precision change of recovery went from
    -4.9 to -1.0 points, cyclists' from -5.7 to +1.0, vehicles' from -2.6 to -0.8 (see
    :attr:`recovery_anchor_bandwidth` for the default time-local offsets)."""
    recovery_anchor_detections: int | None = None
    """Only the track's this many detections with the most points give the offset (the size
    correction's reliability order, Sec. 3.3); ``None``: all of them (not in the paper; on tuning
    seeds 11-14 all beat 3 and 1, as the detections' own jitter averages out)."""
    recovery_anchor_bandwidth: float | None = 1.0
    """Seconds: each row's offset is the mean of the detections' offsets weighted by a Gaussian
    of their time distance with this standard deviation, so the boxes follow a propagation that
    drifts (estimated flow); ``None``: one offset per track (not in the paper). Tuning seeds:
    with ICP flow (seed 12) vehicle recovery precision -1.8 / -4.6 with one offset per track,
    -0.2 / -0.7 with 1 s (0.5 s: -0.1 / -0.5); with GT flow, where propagation does not drift,
    1 s costs vehicles up to 1.1 points against one offset (0.5 s: up to 2.4)."""
    recovery_duplicate_iou: float | None = 0.1
    """Recovered rows whose box overlaps a kept (filtered) track's box in the same frame with BEV
    IoU above this are dropped; ``None``: kept (the paper). Not in the paper: a removed track is
    often a fragment of an object another track already labels (on the benchmark's seed-7
    sequences one such pedestrian fragment, 43 rows over a kept track, was the whole -3 point
    precision drop of recovery at both IoU sets); the rule of :attr:`backward_stop_iou`."""
    recovery_duplicate_inside: float | None = 0.5
    """Recovered rows with more than this share of their BEV area inside a kept track's box of
    the same frame are dropped too; ``None``: not (not in the paper). A small box on a large
    object keeps a small IoU with it: on the benchmark's seed-7 sequences (the fixed world's
    source model, session 8) one recovered "cyclist" track of 9 rows rode on a car that had its
    own vehicle track, 60-81 % of its area inside the car's box at BEV IoU 0.05-0.06, and was the
    whole precision drop of cyclist recovery (-4.1 points with GT flow, -15.8 with ICP flow).
    The same share inside a larger box of another recovered track drops a row too (tuning seed
    12: two such "cyclists" rode on cars that were recovered themselves)."""
    duplicate_inside: float | None = None
    """Rows of the kept (filtered) tracks with more than this share of their BEV area inside a
    larger box of another kept track in the same frame are dropped after the correction
    (:func:`fast3d.refinement.recovery.drop_rows_inside_larger`, the rule
    :attr:`recovery_duplicate_inside` applies to recovered rows); ``None``: kept (the paper).
    Not in the paper. A too-small TTA box at one end of a large vehicle overlaps the vehicle's
    own box at a BEV IoU below the TTA merge's 0.25 and becomes a second track: of the anchor
    head's 428 final vehicle labels on no object (``full`` preset, tightest merge, session 26),
    155 were such boxes, 3.05 m long on vehicles 5.33 m long (medians). With 0.5, the anchor
    head's vehicle labels at IoU 0.7 went from 77.1 / 69.6 to 79.3 / 69.6 % (0.3: 80.1 / 69.6),
    its pedestrian labels' precision from 72.2 to 73.5 %; the center head's from 89.6 to 89.9 and
    75.0 to 75.9 %. Off: removing every false positive (``bench_retrain.py --labels
    METHOD_tp``) moved the re-trained anchor model by +0.8 / +1.3 at Vehicle @0.7, so a third of
    them is below what one training can show."""
    recovery_iou_type: str = "bev"
    """IoU kind of the recovery test, ``"bev"`` or ``"3d"`` (not in the paper; BEV as for
    association)."""

    # ---- backward completion
    backward_upper_fraction: float = 0.7
    """Only points in the upper 70 % of the predicted box count, so ground is ignored (Sec. 3.3)."""
    backward_min_points: int = 1
    """The predicted box must hold at least this many (upper) points to continue (Sec. 3.3:
    "contains points")."""
    backward_max_frames: int | None = None
    """Longest backward extension in frames; ``None``: to the start of the sequence."""
    backward_gate_reference: bool = True
    """Also apply the velocity/direction gates against the track's velocity at its first box, and
    stop where no flow estimate exists (not in the paper, whose gates compare consecutive
    estimates: on the simulated benchmark a walking pedestrian's box slowed step by step onto a
    static structure and was extended over 90 wrong frames)."""
    backward_motion_check: bool = True
    """Also require the mean flow of the predicted box's points to agree with the velocity the
    track's own first detections show (:func:`fast3d.refinement.backward.observed_velocity`),
    within :attr:`backward_motion_tolerance` + :attr:`backward_motion_rel_tolerance` x that
    speed (not in the paper, whose tests only look at the flow and at points being there: a
    pedestrian walking along a static structure has a box holding mostly the structure's points,
    a mean flow of ~0-0.7 m/s that passes the gates, and was completed over 37-94 frames where it
    was elsewhere on the simulated benchmark). Tracks whose detections do not span
    :attr:`backward_motion_min_span` keep the paper's rule."""
    backward_motion_window: float = 1.0
    """Seconds: detections within this time of a track's first detection give its observed
    velocity (not in the paper)."""
    backward_motion_min_span: float = 0.5
    """Seconds: the observed velocity needs detections spanning at least this (not in the paper;
    centre jitter of ~0.1 m makes shorter spans too noisy)."""
    backward_motion_tolerance: float = 0.5
    """m/s, absolute part of the allowed BEV difference between the box's flow velocity and the
    observed velocity (not in the paper)."""
    backward_motion_rel_tolerance: float = 0.3
    """Fraction of the observed speed added to :attr:`backward_motion_tolerance` (not in the
    paper; flow and detection errors grow with speed)."""
    backward_max_flow_m: float = 5.0
    """Metres; points farther than this from the boxes (BEV) cannot flow into them within one
    frame and are skipped (a speed-up only: 50 m/s at 10 Hz)."""
    backward_stop_iou: float = 0.1
    """Stop when the predicted box overlaps (BEV IoU above this) a box of another track in that
    frame (not in the paper: it keeps a late-started duplicate from growing over the earlier
    track of the same object)."""

    motion: TrackerConfig = TrackerConfig()
    """The tracker's flow settings reused by recovery and backward completion: the velocity and
    direction gates, the moving speed, the field of view and the default frame interval."""

    def __post_init__(self) -> None:
        checks = [("min_hit_ratio", 0 <= self.min_hit_ratio <= 1),
                  ("min_track_frames", self.min_track_frames >= 1),
                  ("min_detection_points", self.min_detection_points >= 0),
                  ("smooth_window", self.smooth_window >= 0),
                  ("smooth_min_detections", self.smooth_min_detections >= 2),
                  ("size_top_k", self.size_top_k >= 1),
                  ("static_speed", self.static_speed > 0),
                  ("static_max_spread", self.static_max_spread > 0),
                  ("height_ground_margin", self.height_ground_margin > 0),
                  ("pedestrian_ground_margin", self.pedestrian_ground_margin > 0.2),
                  ("height_ground_band", self.height_ground_band > 0),
                  ("height_min_points", self.height_min_points >= 1),
                  ("height_max_change", 0 <= self.height_max_change < 1),
                  ("height_max_shift", self.height_max_shift >= 0),
                  ("height_rank", self.height_rank >= 1),
                  ("height_max_gap", self.height_max_gap > 0),
                  ("motion_heading_tolerance_deg", self.motion_heading_tolerance_deg is None
                   or 0 < self.motion_heading_tolerance_deg < 90),
                  ("recovery_min_detections", self.recovery_min_detections >= 2),
                  ("recovery_iou", 0 < self.recovery_iou <= 1),
                  ("recovery_match_fraction", 0 < self.recovery_match_fraction <= 1),
                  ("recovery_iou_type", self.recovery_iou_type in ("bev", "3d")),
                  ("recovery_anchor_bandwidth", self.recovery_anchor_bandwidth is None
                   or self.recovery_anchor_bandwidth > 0),
                  ("recovery_duplicate_iou", self.recovery_duplicate_iou is None
                   or 0 <= self.recovery_duplicate_iou < 1),
                  ("recovery_duplicate_inside", self.recovery_duplicate_inside is None
                   or 0 < self.recovery_duplicate_inside < 1),
                  ("duplicate_inside", self.duplicate_inside is None
                   or 0 < self.duplicate_inside < 1),
                  ("recovery_tail", self.recovery_tail in ("keep", "motion", "cut")),
                  ("recovery_anchor", self.recovery_anchor in ("tracker", "detections")),
                  ("recovery_anchor_detections", self.recovery_anchor_detections is None
                   or self.recovery_anchor_detections >= 1),
                  ("backward_upper_fraction", 0 < self.backward_upper_fraction <= 1),
                  ("backward_min_points", self.backward_min_points >= 1),
                  ("backward_stop_iou", 0 <= self.backward_stop_iou <= 1),
                  ("backward_max_flow_m", self.backward_max_flow_m > 0),
                  ("backward_motion_window", self.backward_motion_window > 0),
                  ("backward_motion_min_span", self.backward_motion_min_span > 0),
                  ("backward_motion_tolerance", self.backward_motion_tolerance >= 0),
                  ("backward_motion_rel_tolerance", self.backward_motion_rel_tolerance >= 0)]
        # class lists: a misspelt name would silently switch a rule off
        checks += [(name, set(getattr(self, name)) <= set(CLASS_NAMES))
                   for name in ("height_all_classes", "footprint_all_classes", "square_classes",
                                "static_classes",
                                "motion_heading_classes", "height_classes")]
        for name, ok in checks:
            if not ok:
                raise ConfigError(f"RefinementConfig.{name} has an invalid value {getattr(self, name)!r}")
