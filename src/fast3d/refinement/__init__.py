"""Pseudo-label refinement (FAST3D, Sec. 3.3): filtering, correction, recovery, backward completion
(and, not in the paper, track smoothing)."""

from .backward import backward_complete, observed_velocity
from .config import RefinementConfig
from .correction import correct_tracks, static_tracks, top_k_detection_rows, trim_empty_tails
from .filtering import FEW_POINTS, LOW_HIT_RATIO, TOO_SHORT, filter_reasons, filter_tracks, track_stats
from .recovery import (drop_duplicate_rows, drop_rows_inside_larger, inside_share, propagate_by_flow,
                       recover_tracks, trim_recovered_tails)
from .smoothing import smooth_centres
from .refine import STAGES, frame_times, refine, stage_summary

__all__ = ["RefinementConfig", "refine", "STAGES", "stage_summary", "frame_times",
           "filter_tracks", "filter_reasons", "track_stats", "LOW_HIT_RATIO", "TOO_SHORT",
           "FEW_POINTS", "correct_tracks", "static_tracks", "top_k_detection_rows", "trim_empty_tails",
           "recover_tracks", "propagate_by_flow", "backward_complete", "observed_velocity",
           "trim_recovered_tails", "drop_duplicate_rows", "drop_rows_inside_larger", "inside_share",
           "smooth_centres"]
