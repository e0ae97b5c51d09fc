"""Configuration of the scene-flow stage (Sec. 3.2 uses flow; Sec. 4.1 prepares the clouds).

One frozen dataclass per component, every field with its unit. The paper's own flow estimator is
PointPWC-Net (Sec. 4.1), which cannot be used here (no weights, no GPU); the default estimator is
the training-free rigid-cluster method of ICP-Flow (Lin & Caesar, CVPR 2024), whose constants are
cited as such. Presets are Python objects (:data:`GROUND_PRESETS`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

from ..errors import ConfigError


def _positive(obj, *names: str) -> None:
    for n in names:
        if not getattr(obj, n) > 0:
            raise ConfigError(f"{type(obj).__name__}.{n} must be > 0, got {getattr(obj, n)!r}")


@dataclass(frozen=True)
class GroundConfig:
    """RANSAC ground removal (Sec. 4.1: "we use RANSAC to remove ground points").

    The plane is fitted in the world frame (z up). ``method="local"`` fits one plane per square
    tile of the x-y plane (piecewise ground for slopes and uneven roads) and falls back to the
    global plane in tiles with too few points or an implausible local plane.
    """

    method: Literal["global", "local", "none"] = "local"
    """``global``: one plane; ``local``: one plane per tile; ``none``: keep every point."""
    distance: float = 0.25
    """m, a point at most this far above the plane (or anywhere below it) is ground."""
    fit_distance: float = 0.10
    """m, inlier band used while scoring RANSAC hypotheses (tighter than ``distance``)."""
    max_slope_deg: float = 15.0
    """degrees, planes whose normal is tilted more than this from world +z are rejected."""
    iterations: int = 100
    """RANSAC hypotheses per plane."""
    sample_points: int = 4000
    """points drawn at random to score hypotheses (speed; all points are classified)."""
    low_fraction: float = 0.5
    """RANSAC samples the lowest this fraction of random draws from each tile (ground lies
    low)."""
    tile_size: float = 16.0
    """m, side of a local tile (``method="local"``)."""
    min_tile_points: int = 150
    """points a tile needs for its own plane; fewer -> the global plane is used."""
    tile_sample_points: int = 256
    """points drawn per tile to score its hypotheses (``iterations`` hypotheses per tile)."""
    max_below_fraction: float = 0.05
    """a local plane with more than this fraction of its tile's points clearly below it
    (``2 * distance``) is rejected, e.g. a car roof fitted instead of the road."""

    raised_level: bool = True
    """``method="local"``: also find a raised ground level per tile (sidewalk slabs) and keep
    it out of the clustering, so that people on a sidewalk do not merge into one cluster with
    it; these points are not reported as ground and can still get an object's motion."""
    raised_min_fraction: float = 0.3
    """fraction of a tile's remaining points a raised ground level must hold."""
    raised_max_height: float = 0.5
    """m, a raised level must lie at most this high (mean) above the tile's ground plane:
    curbs and sidewalk slabs are 0.1-0.3 m high, whereas the flat roofs of cars (1.4-1.7 m)
    and the heads of a crowd passed the plane test too and were then kept out of the
    clustering (their objects lost those points); 0 disables."""

    def __post_init__(self) -> None:
        if self.method not in ("global", "local", "none"):
            raise ConfigError(f"GroundConfig.method must be global, local or none, got {self.method!r}")
        _positive(self, "distance", "fit_distance", "max_slope_deg", "iterations", "sample_points",
                  "tile_size", "min_tile_points", "tile_sample_points")
        if not 0 < self.low_fraction <= 1:
            raise ConfigError(f"GroundConfig.low_fraction must be in (0, 1], got {self.low_fraction}")
        if not 0 <= self.max_below_fraction <= 1:
            raise ConfigError("GroundConfig.max_below_fraction must be in [0, 1], "
                              f"got {self.max_below_fraction}")


@dataclass(frozen=True)
class ICPFlowConfig:
    """Rigid motion of clustered objects (ICP-Flow, CVPR 2024), training-free.

    Non-ground points of both frames are clustered jointly; each cluster (or a pair of clusters
    that did not touch) gets a rigid transform initialised from a histogram of point displacements
    and refined with point-to-point ICP; implausible transforms are rejected (zero flow).
    """

    ground: GroundConfig = field(default_factory=GroundConfig)
    """ground removal applied to both frames before clustering."""
    max_range: float = 100.0
    """m, points farther than this from the sensor (x-y) are not clustered (zero flow)."""
    voxel: float = 0.35
    """m, voxel side of the connected-components clustering (26-neighbourhood)."""
    fine_voxel: float = 0.2
    """m, frame-t components larger than ``max_cluster_extent`` are split again with this
    voxel (objects touching structures); 0 disables."""
    fine_extent: float = 12.0
    """m, frame-t components longer than this in x or y are split again with ``fine_voxel``
    (after the floor split); 0 means ``max_cluster_extent``. 12 m instead of 20 m: a
    pedestrian beside a parked car and a hedge makes components of 11-12 m."""
    person_split_extent: float = 6.0
    """m, frame-t components longer than this (but below ``fine_extent``) give up their
    pedestrian-sized pieces (``small_extent`` long, ``person_min_height`` tall) after the floor
    split as candidates of their own, the rest staying whole so that vehicles are not broken
    up (a pedestrian next to a parked car); 0 disables (not in ICP-Flow)."""
    person_min_height: float = 1.0
    """m, height a piece needs to be split off that way (a standing person; vehicle pieces of
    that footprint are mostly lower)."""
    floor_band: float = 0.2
    """m, before that finer split, points within this height of the lowest point of their
    ``floor_cell`` square (a sidewalk that RANSAC kept, the foot of a hedge) are taken off,
    so that a pedestrian standing on it separates from its surroundings; 0 disables (not in
    ICP-Flow, whose ground removal is assumed perfect)."""
    floor_cell: float = 1.0
    """m, x-y cell of that floor layer."""
    min_cluster_points: int = 8
    """points (both frames together) a two-frame cluster needs to be considered."""
    huge_margin: float = 1.0
    """m, a frame-t component inside a too-large two-frame cluster is matched against the
    frame-t+1 points of that cluster within its x-y bounds grown by this (and ``max_speed``)."""
    spatial_targets: Literal["lone", "all", "none"] = "lone"
    """which candidates also take as targets every frame-t+1 point within their frame-t x-y
    bounds grown by ``huge_margin`` (``max_speed * dt`` for lone ones): ``lone``: clusters seen
    at t only (a part that moved beyond itself); ``all``: every candidate (recovers parts of
    objects outside their two-frame cluster, but adds neighbours); ``none``."""
    lone_min_points: int = 30
    """points a cluster seen at t only needs to become a candidate with spatial targets (tiny
    ones match anything nearby)."""
    retry_margin: float = 2.0
    """m, candidates whose targets explain fewer than ``min_inlier_ratio`` of their points are
    registered again against every frame-t+1 point within their x-y bounds grown by this
    (objects broken into several clusters); 0 disables."""
    neighbour_distance: float = 1.0
    """m, a candidate whose points lie this close to a larger moving candidate takes that
    candidate's motion where it explains its points as well as its own fit (fragments of one
    object); 0 disables."""
    line_distance: float = 2.0
    """m, a candidate that is a single scan line (see ``line_extent``) within this of a
    larger moving candidate takes its motion without further test (a beam's hit line on a
    roof or a side does not move with the object); 0 disables (not in ICP-Flow)."""
    line_extent: float = 0.3
    """m, candidates whose middle principal side is below this are line-like."""
    retry_min_points: int = 30
    """frame-t fitting points a candidate needs to be retried."""
    min_source_points: int = 4
    """frame-t points an object candidate (a component of frame t) needs."""
    max_cluster_extent: float = 20.0
    """m, clusters longer than this in x or y (buildings, vegetation walls) are kept static."""
    max_speed: float = 35.0
    """m/s, largest plausible object speed; bounds the histogram and rejects larger transforms
    (ICP-Flow bounds translation the same way)."""
    hist_bin: float = 0.2
    """m, bin of the x-y displacement histogram that initialises each translation."""
    hist_points: int = 64
    """points per frame and cluster drawn to build the displacement histogram."""
    hist_peaks: int = 1
    """histogram peaks tried as initial translations (plus "no motion")."""
    prune_after: int = 2
    """ICP iterations after which only each candidate's best hypothesis is refined further."""
    icp_points: int = 200
    """at most this many source points per cluster are used to fit (all points get flow)."""
    icp_iterations: int = 8
    """ICP iterations (all clusters are refined together, batched)."""
    icp_trim: float = 1.0
    """fraction of each candidate's closest correspondences used after pruning (trimmed ICP,
    robust to a few points of a neighbour in the candidate); 1 uses all."""
    icp_max_dist: float = 0.6
    """m, correspondences farther apart than this are ignored in the first ICP iteration."""
    icp_min_dist: float = 0.25
    """m, correspondence gate reached (linearly) by the last iteration."""
    inlier_dist: float = 0.15
    """m, a transformed source point within this of the target cloud counts as an inlier."""
    min_inlier_ratio: float = 0.5
    """transforms explaining fewer source points than this fraction are rejected."""
    min_improvement: float = 0.25
    """fraction by which the transform must lower the RMS residual (capped at ``icp_max_dist``)
    of the identity (no motion), else the cluster is static (walls and poles slide under ICP
    without a real gain)."""
    motion_model: Literal["planar", "rigid"] = "planar"
    """ICP's motion model: ``rigid``: full 3-D rotation and translation (ICP-Flow);
    ``planar``: yaw and x-y translation only (road users move on the ground; with a full
    3-D fit the scan lines of a far vehicle side slide onto the next beam row, a vertical
    jump of 0.5-0.9 m that the grade test then rejects)."""
    small_extent: float = 1.5
    """m, candidates at most this long in x and y (pedestrian-sized) need only
    ``small_min_improvement`` over no motion and are fitted as ``small_planar`` says; 0: none
    is small. (Not in ICP-Flow, which treats all clusters alike.)"""
    small_min_improvement: float = 0.1
    """``min_improvement`` of small candidates: a walker moves 0.1-0.2 m per frame, close to
    the point spacing, and swings its limbs, so its fit lowers the residual of no motion by
    only 10-25 %."""
    small_planar: bool = True
    """small candidates are fitted with an x-y translation only (no rotation, no vertical
    motion): a pedestrian's swinging limbs and one-sided view make ICP tilt, climb and turn
    it, whereas its box only needs the mean motion (a departure from ICP-Flow's full 3-D
    transform)."""
    static_speed: float = 0.25
    """m/s, transforms slower than this are snapped to zero motion (sensor noise level)."""
    max_grade: float = 0.15
    """largest vertical / horizontal motion ratio (road grade) of an accepted transform."""
    z_tolerance: float = 0.05
    """m, vertical motion always allowed on top of ``max_grade`` (fit noise)."""
    max_tilt_deg: float = 10.0
    """degrees, rotations tilting the cluster out of the x-y plane more than this are dropped
    (translation only)."""
    max_yaw_rate_deg: float = 150.0
    """degrees/s, largest plausible yaw rate of an object; faster turns are dropped
    (translation only)."""
    thin_extent: float = 0.3
    """m, candidates thinner than this in x-y (and 3x longer) are flat: ICP slides along a
    plane, so their motion along it is kept only with ``thin_inlier_gain``."""
    thin_inlier_gain: float = 0.12
    """a flat candidate keeps its motion along itself only if that raises the fraction of its
    points within ``inlier_dist`` of the next frame by this much over its motion along the
    normal alone."""
    split_gain: float = 0.8
    """a frame-t component of a larger two-frame cluster keeps its own motion only if its RMS
    residual is below this fraction of the residual under the cluster's motion."""
    pair_max_size_ratio: float = 3.0
    """two clusters (one per frame) are paired only if their point counts differ less than this."""
    attach_ground: bool = True
    """ground-labelled points inside the x-y footprint of a moving object take its motion
    (wheels and lower body; the road under a vehicle is occluded)."""
    raised_attach_distance: float = 0.3
    """m, raised-ground points this close to a moving candidate longer than
    ``small_extent`` take its motion (a car's lower body at the height of a nearby sidewalk
    slab); 0 disables."""
    raised_attach_steps: int = 3
    """times that attachment grows from the newly attached points."""
    seed: int = 0
    """seed of the random subsampling (deterministic output)."""

    def __post_init__(self) -> None:
        _positive(self, "max_range", "voxel", "min_cluster_points", "min_source_points",
                  "lone_min_points", "max_cluster_extent",
                  "max_speed", "hist_bin", "hist_points", "hist_peaks", "icp_points",
                  "icp_iterations", "icp_max_dist", "icp_min_dist", "inlier_dist",
                  "max_tilt_deg", "max_grade", "thin_extent",
                  "max_yaw_rate_deg", "pair_max_size_ratio")
        if not 0 <= self.min_inlier_ratio <= 1:
            raise ConfigError("ICPFlowConfig.min_inlier_ratio must be in [0, 1], "
                              f"got {self.min_inlier_ratio}")
        if self.spatial_targets not in ("lone", "all", "none"):
            raise ConfigError(f"ICPFlowConfig.spatial_targets must be lone, all or none, "
                              f"got {self.spatial_targets!r}")
        if self.motion_model not in ("planar", "rigid"):
            raise ConfigError(f"ICPFlowConfig.motion_model must be planar or rigid, "
                              f"got {self.motion_model!r}")
        if self.icp_min_dist > self.icp_max_dist:
            raise ConfigError("ICPFlowConfig.icp_min_dist must be <= icp_max_dist")


@dataclass(frozen=True)
class NNFlowConfig:
    """Nearest-neighbour flow: each point moves to its nearest neighbour in the next frame."""

    ground: GroundConfig = field(default_factory=GroundConfig)
    """ground removal; ground points of frame t get zero flow and are no neighbours."""
    max_distance: float = 2.0
    """m, neighbours farther than this are treated as no match (zero flow)."""

    def __post_init__(self) -> None:
        _positive(self, "max_distance")


@dataclass(frozen=True)
class ZeroFlowConfig:
    """Zero flow: the whole scene is static in the world frame (ego motion removed)."""


#: named ground-removal presets (Python objects, CONVENTIONS rule 4)
GROUND_PRESETS: dict[str, GroundConfig] = {
    "local": GroundConfig(),
    "global": GroundConfig(method="global"),
    "none": GroundConfig(method="none"),
}


def config_to_dict(cfg) -> dict:
    """Plain dict of a config (for saving the resolved config beside outputs)."""
    return {"type": type(cfg).__name__, **asdict(cfg)}
