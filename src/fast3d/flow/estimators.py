"""The scene-flow estimators behind :class:`~fast3d.flow.interface.FlowEstimator` (Sec. 3.2).

- :class:`ICPFlowEstimator` (default, ``"icp"``): rigid motion of clustered objects (ICP-Flow).
- :class:`NNFlowEstimator` (``"nn"``): each non-ground point moves to its nearest neighbour in
  the next frame (world frame), a classic lower bound.
- :class:`ZeroFlowEstimator` (``"zero"``): the static-world baseline (ego motion removed, so the
  zero field is exact for everything that does not move).

Every estimator returns the flow of *all* points of frame ``t`` in the world frame.
"""

from __future__ import annotations

import zlib
from collections import OrderedDict

import numpy as np
from scipy.spatial import cKDTree

from ..errors import DataError
from ..records import Flow, Frame
from .config import GroundConfig, ICPFlowConfig, NNFlowConfig, ZeroFlowConfig
from .icp_flow import rigid_flow
from .prepare import PreparedFrame, prepare_frame


def pair_dt(frame_t: Frame, frame_next: Frame) -> float:
    """Seconds between two frames (absolute, so backward flow works too)."""
    dt = abs(frame_next.timestamp - frame_t.timestamp)
    if not dt > 0:
        raise DataError(frame_t.frame_id, f"frames {frame_t.frame_id} and {frame_next.frame_id} "
                                          "have the same timestamp; flow needs dt > 0")
    return dt


def frame_rng(frame: Frame, seed: int) -> np.random.Generator:
    """Random generator seeded by ``seed`` and the frame id (order-independent results)."""
    return np.random.default_rng([seed, zlib.crc32(frame.frame_id.encode())])


class _PreparedCache:
    """The last few prepared frames, so a sequence prepares each frame once, not twice."""

    def __init__(self, ground: GroundConfig, seed: int, size: int = 2):
        self.ground, self.seed, self.size = ground, seed, size
        self._items: OrderedDict = OrderedDict()

    def get(self, frame: Frame) -> PreparedFrame:
        key = (frame.frame_id, frame.timestamp, len(frame), frame.pose.tobytes())
        hit = self._items.get(key)
        if hit is None:
            hit = prepare_frame(frame, self.ground, frame_rng(frame, self.seed))
            self._items[key] = hit
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return hit

    def __getstate__(self) -> dict:
        # an estimator sent to a worker process (fast3d.flow.interface.write_flows) goes
        # without the frames it has prepared
        return {**self.__dict__, "_items": OrderedDict()}


class ICPFlowEstimator:
    """Default estimator: rigid motion of clustered objects (ICP-Flow, CVPR 2024)."""

    name = "icp"

    def __init__(self, cfg: ICPFlowConfig | None = None, workers: int = 1):
        self.config = cfg or ICPFlowConfig()
        self.workers = workers
        self._cache = _PreparedCache(self.config.ground, self.config.seed)

    def estimate(self, frame_t: Frame, frame_next: Frame) -> Flow:
        dt = pair_dt(frame_t, frame_next)
        pt, pn = self._cache.get(frame_t), self._cache.get(frame_next)
        res = rigid_flow(pt, pn, dt, self.config, frame_rng(frame_t, self.config.seed + 1),
                         self.workers)
        return Flow(res.flow, dt=dt, is_ground=pt.is_ground, frame_id=frame_t.frame_id)


class NNFlowEstimator:
    """Nearest-neighbour baseline: flow = nearest non-ground point of ``t + 1`` minus the point."""

    name = "nn"

    def __init__(self, cfg: NNFlowConfig | None = None, workers: int = 1):
        self.config = cfg or NNFlowConfig()
        self.workers = workers
        self._cache = _PreparedCache(self.config.ground, 0)

    def estimate(self, frame_t: Frame, frame_next: Frame) -> Flow:
        dt = pair_dt(frame_t, frame_next)
        pt, pn = self._cache.get(frame_t), self._cache.get(frame_next)
        flow = np.zeros((len(pt.world), 3), np.float32)
        src = np.nonzero(~pt.is_ground)[0]
        dst = pn.world[~pn.is_ground]
        if len(src) and len(dst):
            dist, idx = cKDTree(dst).query(pt.world[src], k=1, workers=self.workers,
                                           distance_upper_bound=self.config.max_distance)
            ok = np.isfinite(dist)
            flow[src[ok]] = (dst[idx[ok]] - pt.world[src[ok]]).astype(np.float32)
        return Flow(flow, dt=dt, is_ground=pt.is_ground, frame_id=frame_t.frame_id)


class ZeroFlowEstimator:
    """Static-world baseline: zero world-frame flow for every point."""

    name = "zero"

    def __init__(self, cfg: ZeroFlowConfig | None = None, workers: int = 1):
        self.config = cfg or ZeroFlowConfig()

    def estimate(self, frame_t: Frame, frame_next: Frame) -> Flow:
        dt = pair_dt(frame_t, frame_next)
        return Flow(np.zeros((len(frame_t), 3), np.float32), dt=dt, frame_id=frame_t.frame_id)
