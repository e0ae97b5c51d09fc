"""Stages that hand off through named folders on disk, so a killed run resumes (ST3D/MS3D style).

Every stage of the main job writes its outputs under ``<run>/<stage>/`` and, when (and only when)
it has finished, a marker ``<run>/<stage>/done.json``::

    {"schema": "fast3d.stage", "schema_version": 1, "stage": "<name>",
     "seconds": <float>, "finished_at": "<UTC ISO time>", "result": {...}}

``result`` is the stage's small JSON summary (metrics, paths relative to the run folder). A stage
whose marker exists is skipped and its ``result`` returned; a stage without one runs again
(its own per-file outputs, written atomically, let it skip the work it had already finished).
The run's resolved config is ``<run>/config.yaml``; resuming with a different config is refused.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import yaml

from ..artifacts import atomic_write_json as _write_json
from ..artifacts import atomic_write_text
from ..errors import ConfigError, DataError

SCHEMA = "fast3d.stage"
SCHEMA_VERSION = 1
CONFIG_NAME = "config.yaml"


def atomic_write_json(path: str | Path, obj) -> Path:
    """JSON (numpy scalars and arrays, paths allowed) written atomically."""
    return _write_json(path, obj, indent=2, default=_json_default)


def _json_default(o):
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class StageStore:
    """The stages of one run folder.

    Args:
        root: the run folder.
        log: ``(message) -> None`` progress sink (default: nothing).
    """

    def __init__(self, root: str | Path, log: Callable[[str], None] | None = None):
        self.root = Path(root)
        self.log = log or (lambda msg: None)
        self.timings: dict[str, float] = {}

    def path(self, name: str) -> Path:
        return self.root / name

    def result(self, name: str) -> dict | None:
        """The ``result`` of a finished stage, ``None`` if it has not finished."""
        marker = self.path(name) / "done.json"
        if not marker.is_file():
            return None
        try:
            data = json.loads(marker.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(marker, f"unreadable stage marker ({exc}); delete it to rerun the stage") from None
        if data.get("schema") != SCHEMA or "result" not in data:
            raise DataError(marker, "not a fast3d stage marker; delete it to rerun the stage")
        self.timings.setdefault(name, float(data.get("seconds", 0.0)))
        return data["result"]

    def run(self, name: str, fn: Callable[[Path], dict]) -> dict:
        """Run stage ``name`` unless finished: ``fn(stage_dir) -> result`` then the marker."""
        done = self.result(name)
        if done is not None:
            self.log(f"[{name}] done earlier, skipped")
            return done
        out = self.path(name)
        out.mkdir(parents=True, exist_ok=True)
        self.log(f"[{name}] started")
        t0 = time.perf_counter()
        result = fn(out)
        if not isinstance(result, dict):
            raise TypeError(f"stage {name} must return a dict, got {type(result).__name__}")
        sec = time.perf_counter() - t0
        atomic_write_json(out / "done.json", {
            "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "stage": name, "seconds": sec,
            "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "result": result})
        self.timings[name] = sec
        self.log(f"[{name}] finished in {sec:.1f} s")
        return json.loads((out / "done.json").read_text())["result"]

    def check_config(self, cfg_dict: dict, ignore: tuple[str, ...] = (),
                     extends: dict[str, Callable[[object, object], bool]] | None = None) -> list[str]:
        """Save the resolved run config, or refuse to resume a folder made with another one.

        Top-level keys in ``ignore`` (e.g. the device) may differ on resume; the file keeps the
        first invocation's values. A key in ``extends`` may differ when ``extends[key](old, new)``
        says the new value only *adds* stages (e.g. more methods): every finished stage stays
        valid, so the run resumes and the file is rewritten with the new config.

        Returns:
            the keys by which the run was extended (empty for a new or an unchanged run).
        """
        path = self.root / CONFIG_NAME
        text = "# fast3d run: resolved config (schema_version 1)\n" + \
            yaml.safe_dump({"schema_version": 1, **cfg_dict}, sort_keys=False)
        if not path.is_file():
            atomic_write_text(path, text)
            return []
        try:
            old = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError:
            raise DataError(path, "unreadable run config; remove the folder or pick another --out") from None
        old.pop("schema_version", None)
        extends = extends or {}
        diff = sorted(k for k in set(old) | set(cfg_dict)
                      if k not in ignore and old.get(k) != cfg_dict.get(k))
        refused = [k for k in diff if k not in extends or not extends[k](old.get(k), cfg_dict.get(k))]
        if refused:
            raise ConfigError(f"{self.root}: this run folder was started with a different config "
                              f"(differs in {refused}); resume with the same preset or use a new --out")
        if diff:
            kept = {k: old[k] for k in ignore if k in old}  # the first invocation's values
            atomic_write_text(path, "# fast3d run: resolved config (schema_version 1)\n" + yaml.safe_dump(
                {"schema_version": 1, **cfg_dict, **kept}, sort_keys=False))
        return diff
