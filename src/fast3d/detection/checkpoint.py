"""A training run folder on disk: checkpoint, resolved config, training log.

``<run>/`` holds

==================  =============================================================================
file                content
==================  =============================================================================
``config.yaml``     the resolved :class:`~fast3d.detection.config.TrainConfig` (schema_version 1)
``checkpoint.pt``   ``torch.save`` dict: ``schema`` ("fast3d.detector"), ``schema_version`` (1),
                    ``epoch`` (epochs completed), ``model``, ``optimizer``, ``scheduler`` state
                    dicts, ``config`` (the YAML's dict), ``history`` (one dict of mean losses and
                    frames/s per epoch), ``init_from`` / ``init_digest`` (the folder and the
                    weights' short SHA-256 a fine-tuning started from; ``None`` from scratch)
``train_log.json``  ``history`` again, as JSON, for people and plots
==================  =============================================================================

Everything is written atomically (temporary file, then rename): a killed run resumes from the last
completed epoch.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
import yaml

from ..artifacts import atomic_write, atomic_write_text
from ..errors import ConfigError, DataError

SCHEMA = "fast3d.detector"
SCHEMA_VERSION = 1
CHECKPOINT = "checkpoint.pt"
CONFIG = "config.yaml"
LOG = "train_log.json"


def save_checkpoint(run_dir: Path, state: dict) -> Path:
    """Write ``checkpoint.pt`` and ``train_log.json`` atomically."""
    state = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, **state}
    path = atomic_write(Path(run_dir) / CHECKPOINT, lambda fh: torch.save(state, fh))
    atomic_write_text(Path(run_dir) / LOG, json.dumps({"schema_version": SCHEMA_VERSION,
                                                        "history": state.get("history", [])},
                                                       indent=1))
    return path


def load_checkpoint(run_dir: str | Path, map_location="cpu") -> dict:
    """Read ``<run>/checkpoint.pt``; :class:`DataError` if absent or not a fast3d checkpoint."""
    path = Path(run_dir) / CHECKPOINT
    if not path.is_file():
        raise DataError(path, "no checkpoint (train a model into this folder first)")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        raise DataError(path, f"not a readable checkpoint ({type(exc).__name__})") from None
    if not isinstance(state, dict) or state.get("schema") != SCHEMA:
        raise DataError(path, f"not a {SCHEMA} checkpoint")
    if int(state.get("schema_version", 0)) > SCHEMA_VERSION:
        raise DataError(path, f"checkpoint schema {state['schema_version']} is newer than this "
                              f"fast3d reads ({SCHEMA_VERSION})")
    return state


def read_run_config(run_dir: str | Path):
    """The resolved :class:`TrainConfig` saved in ``<run>/config.yaml``."""
    from .config import TrainConfig, config_from_dict
    path = Path(run_dir) / CONFIG
    if not path.is_file():
        raise DataError(path, "no config.yaml in the run folder")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise DataError(path, f"not valid YAML ({str(exc).splitlines()[0]})") from None
    data.pop("schema_version", None)
    det = data.get("detector")
    if isinstance(det, dict) and "yaw_encoding" not in det:
        # saved before the center head coded the yaw axis + direction and wrote 3x3 targets:
        # its weights are CenterPoint's (sin, cos) head
        det.setdefault("yaw_encoding", "sincos")
        det.setdefault("regression_radius", 0)
    if isinstance(det, dict) and "size_prior" not in det:
        det["size_prior"] = False  # saved before the class size prior: plain log sizes
    try:
        return config_from_dict(TrainConfig, data, "config")
    except ConfigError as exc:
        raise DataError(path, str(exc)) from None
