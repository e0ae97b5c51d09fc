"""The box convention of fast3d, written once.

Every box in fast3d is a row of a ``float64 (N, 7)`` array::

    [x, y, z, l, w, h, yaw]

- ``x, y, z``: the box's geometric centre, in metres, in the frame named by the record
  (sensor, ego or world).
- ``l, w, h``: full extents along the box's own x (heading), y and z axes (``l`` along the heading).
- ``yaw``: heading, counter-clockwise about +z from +x, wrapped to ``[-pi, pi)``.

This is OpenPCDet's ``[x, y, z, dx, dy, dz, heading]``. Corners, top view, box coordinates
(box +x along the heading, box +y to its left, z up)::

                 +x (heading)
                  ^
         3 -------|------- 0          corner k = 0..3 at z - h/2 (bottom),
         |        |        |          corner k + 4 directly above it (top).
    +y <-|--------c        |
         |                 |          0: (+l/2, +w/2)    1: (+l/2, -w/2)
         2 --------------- 1          2: (-l/2, -w/2)    3: (-l/2, +w/2)

:func:`corners` returns all 8 in that order; :func:`bev_corners` returns the 4 BEV corners
counter-clockwise (0, 3, 2, 1), the order the IoU code relies on.

Every other layout (KITTI's camera-frame bottom-centre ``h, w, l, x, y, z, ry``, AV2 quaternions,
Waymo protos) is converted to this inside its loader and nowhere else.
"""

from __future__ import annotations

import numpy as np

# Corner signs (along l, along w, along h) for corners 0..7, see the module docstring.
_CORNER_SIGNS = np.array(
    [[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
     [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]], dtype=np.float64) * 0.5
# Counter-clockwise BEV order (in a right-handed x-y plane): 0 (+,+), 3 (-,+), 2 (-,-), 1 (+,-).
_BEV_CCW = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64) * 0.5


def as_boxes(boxes, name: str = "boxes") -> np.ndarray:
    """Validate and return ``float64 (N, 7)``; raise ``ValueError`` with a one-line reason."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return b.reshape(0, 7)
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"{name} must have shape (N, 7) [x, y, z, l, w, h, yaw], got {b.shape}")
    if not np.isfinite(b).all():
        raise ValueError(f"{name} contains NaN or Inf")
    return np.ascontiguousarray(b)


def wrap_yaw(yaw):
    """Wrap angles (radians, any shape) to ``[-pi, pi)``."""
    y = np.asarray(yaw, dtype=np.float64)
    return (y + np.pi) % (2.0 * np.pi) - np.pi


def yaw_difference(a, b):
    """Smallest signed angle ``a - b`` in ``[-pi, pi)`` (broadcasts)."""
    return wrap_yaw(np.asarray(a, np.float64) - np.asarray(b, np.float64))


def corners(boxes) -> np.ndarray:
    """The 8 corners of each box, ``(N, 8, 3)``, in the order of the module docstring."""
    b = as_boxes(boxes)
    local = b[:, None, 3:6] * _CORNER_SIGNS[None]  # (N, 8, 3)
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    x = local[..., 0] * c[:, None] - local[..., 1] * s[:, None]
    y = local[..., 0] * s[:, None] + local[..., 1] * c[:, None]
    return np.stack([x, y, local[..., 2]], axis=-1) + b[:, None, 0:3]


def bev_corners(boxes) -> np.ndarray:
    """The 4 BEV corners of each box, ``(N, 4, 2)``, counter-clockwise."""
    b = as_boxes(boxes)
    local = b[:, None, 3:5] * _BEV_CCW[None]  # (N, 4, 2)
    c, s = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    x = local[..., 0] * c - local[..., 1] * s + b[:, None, 0]
    y = local[..., 0] * s + local[..., 1] * c + b[:, None, 1]
    return np.stack([x, y], axis=-1)


def transform_boxes(boxes, pose) -> np.ndarray:
    """Apply a rigid ``(4, 4)`` pose to boxes: centres are transformed, yaw follows the pose's
    rotation about z, sizes are kept. Returns ``(N, 7)``.

    The pose is assumed to rotate mainly about z (ego poses of driving data); its roll and pitch
    move the centres correctly but boxes stay upright.
    """
    b = as_boxes(boxes).copy()
    t = np.asarray(pose, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"pose must be (4, 4), got {t.shape}")
    b[:, 0:3] = b[:, 0:3] @ t[:3, :3].T + t[:3, 3]
    b[:, 6] = wrap_yaw(b[:, 6] + np.arctan2(t[1, 0], t[0, 0]))
    return b


def scale_boxes(boxes, factor: float, vertical: bool = True) -> np.ndarray:
    """Scale boxes about the origin (centres and sizes by ``factor``, yaw unchanged); with
    ``vertical=False`` only the horizontal ones (x, y, length, width), z and height unchanged."""
    b = as_boxes(boxes).copy()
    cols = [0, 1, 2, 3, 4, 5] if vertical else [0, 1, 3, 4]
    b[:, cols] *= float(factor)
    return b
