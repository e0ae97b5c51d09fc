"""Files the main job hands between its stages: box folders.

Boxes (detections, pseudo-labels) use the project's box format, one ``<sequence_id>.npz`` per
sequence (:mod:`fast3d.data.boxes_io`), in a folder per stage. Scene flow goes to a flow folder of
:mod:`fast3d.flow.io` (one file per frame, the format of ``fast3d flow``).
"""

from __future__ import annotations

from pathlib import Path

from ..data.boxes_io import read_sequence_boxes, write_sequence_boxes
from ..errors import DataError
from ..records import Boxes


def seq_file(folder: str | Path, sequence_id: str) -> Path:
    """``<folder>/<sequence_id>.npz`` (``/`` in ids replaced)."""
    return Path(folder) / (str(sequence_id).replace("/", "_") + ".npz")


def write_box_folder(folder: str | Path, sequence_id: str, per_frame: list[Boxes]) -> Path:
    return write_sequence_boxes(seq_file(folder, sequence_id), sequence_id, per_frame)


def read_box_folder(folder: str | Path, sequence_ids: list[str]) -> list[list[Boxes]]:
    """Per sequence (in ``sequence_ids`` order), per frame boxes from a box folder."""
    out = []
    for sid in sequence_ids:
        got, per_frame = read_sequence_boxes(seq_file(folder, sid))
        if got != str(sid):
            raise DataError(seq_file(folder, sid), f"holds sequence {got!r}, expected {sid!r}")
        out.append(per_frame)
    return out
