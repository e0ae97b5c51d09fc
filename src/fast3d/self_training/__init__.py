"""Self-training (FAST3D, Sec. 3.4) and the main job ``fast3d run`` (Sec. 4).

- :mod:`.config`: run presets (``quick``, ``full``), self-training and method configs.
- :mod:`.loop`: the cycle logic and its label-free convergence rule (pure core).
- :mod:`.stages`: stage folders with ``done.json`` markers, so a killed run resumes.
- :mod:`.report`: markdown / JSON / plots laid out like the paper's Tables 1-3.
- :mod:`.run`: orchestration of the main job over the other packages.
"""

from .config import (ABLATIONS, BASELINES, FAST3D, FAST3D_TIGHTEST, FAST3D_XY_PEDESTRIANS, PRESETS,
                     MethodConfig, RunConfig, SelfTrainingConfig, SimulationConfig, get_preset)
from .loop import CycleRecord, SelfTrainingResult, pseudo_label_agreement, self_train, should_stop
from .stages import StageStore

__all__ = ["ABLATIONS", "BASELINES", "FAST3D", "FAST3D_TIGHTEST", "FAST3D_XY_PEDESTRIANS", "PRESETS",
           "MethodConfig", "RunConfig", "SelfTrainingConfig", "SimulationConfig", "get_preset", "CycleRecord",
           "SelfTrainingResult", "pseudo_label_agreement", "self_train", "should_stop",
           "StageStore"]
