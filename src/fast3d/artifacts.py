"""Atomic writes for every artifact fast3d puts on disk.

Each writer creates a temporary file in the target's folder and renames it over the target only
once it is complete, so a killed run never leaves a half-written file: a file either exists whole
or not at all, and resuming can trust whatever it finds (CONVENTIONS.md, rule 7).
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np


def atomic_write(path: str | Path, write: Callable[[IO], Any], mode: str = "wb",
                 suffix: str = ".tmp") -> Path:
    """Call ``write(fh)`` on a temporary file beside ``path``, then rename it to ``path``.

    Args:
        path: the target file; its folder is created if needed.
        write: writes the content to the open file object.
        mode: ``"wb"`` or ``"w"`` (text, UTF-8).
        suffix: suffix of the temporary name (some writers pick the format from it, e.g. ``.png``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=suffix)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as fh:
            write(fh)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda fh: fh.write(text), mode="w")


def atomic_write_json(path: str | Path, obj, indent: int = 1, **kwargs) -> Path:
    """Write ``obj`` as JSON (with a trailing newline) to ``path`` atomically."""
    def write(fh):
        json.dump(obj, fh, indent=indent, **kwargs)
        fh.write("\n")
    return atomic_write(path, write, mode="w")


def settings_changes(path: str | Path, record: dict,
                     upgrade: Callable[[dict], dict] | None = None) -> list[str] | None:
    """Top-level keys in which the JSON object in ``path`` differs from ``record`` (compared as
    JSON reads ``record`` back, so tuples equal lists); ``None`` if ``path`` is missing, unreadable
    or not an object. ``upgrade`` maps a record written by older code to the current layout
    first. For folders that resume: results written with other settings must not be mixed with
    new ones."""
    try:
        old = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(old, dict):
        return None
    if upgrade is not None:
        old = upgrade(old)
    new = json.loads(json.dumps(record))
    return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))


def file_digest(path: str | Path) -> str | None:
    """Short SHA-256 of a file's bytes (``None`` if it does not exist): which model file a
    folder of results came from, even when it was re-trained into the same place."""
    import hashlib
    path = Path(path)
    if not path.is_file():
        return None
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def model_identity(run_dir: str | Path) -> dict:
    """What identifies a trained built-in detector for the results made with it: its folder
    and the digests of its ``checkpoint.pt`` and ``calibration.json`` (a re-training or a new
    calibration in the same folder changes them)."""
    run_dir = Path(run_dir)
    return {"model": str(run_dir.resolve()), "checkpoint": file_digest(run_dir / "checkpoint.pt"),
            "calibration": file_digest(run_dir / "calibration.json")}


def atomic_write_npz(path: str | Path, **arrays) -> Path:
    """Write ``arrays`` to ``path`` (compressed ``.npz``) atomically."""
    return atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))


def atomic_save_figure(fig, path: str | Path, **savefig_kwargs) -> Path:
    """Save a matplotlib figure atomically (format from ``path``'s suffix)."""
    path = Path(path)
    return atomic_write(path, lambda fh: fig.savefig(fh, format=path.suffix.lstrip("."),
                                                     **savefig_kwargs), suffix=path.suffix)


def read_npz(path: str | Path, schema: str, version: int) -> dict[str, np.ndarray]:
    """Read a schema-tagged ``.npz`` written by one of fast3d's writers (no pickles).

    Args:
        path: the file.
        schema: the expected value of its ``schema`` key.
        version: the newest ``schema_version`` this fast3d reads.
    Returns:
        ``{key: array}`` of every array in the file.
    Raises:
        DataError: missing, unreadable, another schema, or a newer schema version.
    """
    from .errors import DataError  # artifacts stays importable without the records

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise DataError(path, "file does not exist") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise DataError(path, f"not a readable .npz file ({exc})") from None
    if str(data.get("schema", "")) != schema:
        raise DataError(path, f"not a {schema} file (schema key missing or different)")
    if int(data.get("schema_version", version + 1)) > version:
        raise DataError(path, f"schema version {data.get('schema_version')} is newer than this "
                              f"fast3d reads ({version})")
    return data
