"""Flow-aware tracking (FAST3D, Sec. 3.2): tracks detections through a sequence with scene flow."""

from .classes import track_with_class_check, walking_cyclists
from .config import TrackerConfig
from .motion import gate_velocity, in_fov, mean_flow, points_in_boxes_grid, points_in_world_boxes
from .tracker import associate, track_sequence, weighted_update
from .trackset import ORIGINS, TrackSet

__all__ = ["TrackerConfig", "TrackSet", "ORIGINS", "track_sequence", "track_with_class_check",
           "walking_cyclists", "associate",
           "weighted_update", "gate_velocity", "in_fov", "mean_flow", "points_in_world_boxes",
           "points_in_boxes_grid"]
