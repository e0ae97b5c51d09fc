"""Pseudo-labels of a whole dataset: sequences in parallel, resumable, with a quality report.

Output folder layout (all box files in the project format of :mod:`fast3d.data.boxes_io`,
sensor frame, written atomically)::

    <out>/config.json                     resolved configuration (schema fast3d.pseudo_label_run)
    <out>/<stage>/<sequence_id>.npz       every stage of ALL_STAGES (raw ... completed)
    <out>/final/<sequence_id>.npz         the final pseudo-labels (= completed); written last,
                                          so its presence marks the sequence done (resume)
    <out>/ground_truth/<sequence_id>.npz  the dataset's labels, where it has them (for the report)
    <out>/summary/<sequence_id>.json      boxes per stage, tracks, seconds
    <out>/quality.{json,md}               per-stage quality (when ground truth exists)
    <out>/bev_<sequence_id>.png           tracks over time coloured by stage (one sequence)
    <out>/kitti_tracking/<sid>.txt, <out>/pseudo_labels.pkl   exports, on request

A re-run resumes: finished sequences are skipped. Because a folder must not mix two runs'
pseudo-labels, a re-run whose dataset, detection source, flow source or configuration differs
from ``config.json`` is refused while the folder holds finished sequences.

Sequences are independent: a :class:`concurrent.futures.ProcessPoolExecutor` processes them on the
local cores, each worker holding one sequence in memory.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from ..artifacts import atomic_write_json, settings_changes
from ..data.api import Dataset, open_dataset
from ..data.boxes_io import read_sequence_boxes, write_sequence_boxes
from ..errors import ConfigError, DataError
from ..records import Boxes
from .pipeline import (ALL_STAGES, FINAL_STAGE, PseudoLabelConfig, generate_tracks, stages_to_sensor,
                       with_implied)
from .sources import DetectionSource, load_flows

RUN_SCHEMA = "fast3d.pseudo_label_run"
RUN_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class DatasetSpec:
    """How a worker re-opens the dataset (datasets are opened per process)."""

    path: str
    format: str = "auto"
    dataset: Dataset | None = None  # an already-open dataset (in-process or picklable)

    def open(self) -> Dataset:
        return self.dataset if self.dataset is not None else open_dataset(self.path, self.format)


@dataclass(frozen=True)
class Job:
    data: DatasetSpec
    sequence_id: str
    detections: DetectionSource
    flow_source: str
    out_dir: str
    cfg: PseudoLabelConfig
    stages: tuple[str, ...] = ALL_STAGES
    plot: bool = False
    exports: tuple[str, ...] = ()



def _init_worker() -> None:
    """One core per worker: numba's thread pool would only fight the other workers (torch's is
    limited where a detector is loaded, :class:`~.sources.DetectionSource`)."""
    try:
        import numba
        numba.set_num_threads(1)
    except Exception:  # pragma: no cover
        pass


def process_sequence(job: Job) -> dict:
    """Pseudo-label one sequence and write all its files; returns its summary."""
    t0 = time.perf_counter()
    ds = job.data.open()
    seq = ds.sequence(job.sequence_id)
    frames = [seq.frame(i) for i in range(len(seq))]
    dets = job.detections.load(seq, frames, ds)
    flows = load_flows(job.flow_source, seq, frames)
    t1 = time.perf_counter()
    thr, stages = generate_tracks(frames, dets, flows, job.cfg)
    t2 = time.perf_counter()
    labels = {"raw": dets, "thresholded": thr, **stages_to_sensor(frames, stages)}
    out = Path(job.out_dir)
    sid = job.sequence_id
    for st in job.stages:
        write_sequence_boxes(out / st / f"{sid}.npz", sid, labels[st])
    if frames and frames[0].boxes is not None:
        gt = [f.boxes if f.boxes is not None else Boxes.empty() for f in frames]
        write_sequence_boxes(out / "ground_truth" / f"{sid}.npz", sid, gt)
    summary = {"sequence_id": sid, "frames": len(frames),
               "boxes": {k: int(sum(len(b) for b in v)) for k, v in labels.items()},
               "tracks": {k: v.num_tracks for k, v in stages.items()},
               "seconds_io_flow_detect": t1 - t0, "seconds_track_refine": t2 - t1}
    atomic_write_json(out / "summary" / f"{sid}.json", summary, default=str)
    if job.exports:
        _export(job, ds, frames, labels[FINAL_STAGE])
    if job.plot:
        from .plot import plot_sequence_tracks
        plot_sequence_tracks(out / f"bev_{sid}.png", frames, stages, thr)
    write_sequence_boxes(out / "final" / f"{sid}.npz", sid, labels[FINAL_STAGE])  # marks done
    return summary


EXPORTS = ("kitti-tracking", "pcdet")


def _export(job: Job, ds, frames, final: list[Boxes]) -> None:
    """Final pseudo-labels as KITTI tracking labels / an OpenPCDet-ST3D pickle part."""
    from ..data import exports
    out, sid = Path(job.out_dir), job.sequence_id
    if "kitti-tracking" in job.exports:
        from ..data.kitti_calib import read_calib
        ddir = getattr(ds, "dir", None)
        calib_path = Path(ddir) / "calib" / f"{sid}.txt" if ddir is not None else None
        if calib_path is None or not calib_path.exists():
            raise DataError(job.data.path, "KITTI tracking export needs the KITTI calibration of "
                                           f"sequence {sid}")
        exports.write_kitti_tracking_labels(out / "kitti_tracking" / f"{sid}.txt", final,
                                            read_calib(calib_path))
    if "pcdet" in job.exports:
        part = exports.pcdet_pseudo_labels(final, [f.frame_id for f in frames])
        exports.write_pcdet_pseudo_labels(out / "pcdet" / f"{sid}.pkl", part)


def merge_pcdet_parts(out_dir: str | Path) -> Path | None:
    """Merge ``<out>/pcdet/*.pkl`` into ``<out>/pseudo_labels.pkl`` (ST3D's ``INIT_PS``)."""
    import pickle

    from ..data import exports
    out = Path(out_dir)
    parts = sorted((out / "pcdet").glob("*.pkl"))
    if not parts:
        return None
    merged: dict = {}
    for p in parts:
        with open(p, "rb") as fh:
            merged.update(pickle.load(fh))
    return exports.write_pcdet_pseudo_labels(out / "pseudo_labels.pkl", merged)


def pseudo_label_dataset(dataset_path: str | Path | Dataset, detections: DetectionSource | str,
                         flow_source: str, out_dir: str | Path,
                         cfg: PseudoLabelConfig = PseudoLabelConfig(), workers: int = 1,
                         dataset_format: str = "auto", sequences: list[str] | None = None,
                         progress: Callable[[dict], object] | None = None,
                         plot_sequence: str | None = "first",
                         exports: tuple[str, ...] = ()) -> list[dict]:
    """Pseudo-label every sequence of a dataset (resumable: finished sequences are skipped).

    Args:
        dataset_path: dataset folder (or an open :class:`~fast3d.data.api.Dataset`).
        detections: a :class:`DetectionSource` or a folder of project-format detection files.
        flow_source: ``"gt"``, an estimator name, or a flow folder (see :mod:`.sources`).
        out_dir: output folder (layout in the module docstring).
        cfg: pipeline configuration; saved as ``config.json``.
        workers: processes (1: in this process).
        sequences: a subset of sequence ids (default all).
        progress: called with each finished sequence's summary.
        exports: any of :data:`EXPORTS` (final pseudo-labels, also written for each sequence).
        plot_sequence: sequence whose BEV track picture is drawn (``"first"``: the first one
            processed now; ``None``: none).
    Returns:
        the summaries of the sequences processed now (skipped ones excluded).
    """
    if isinstance(dataset_path, Dataset):
        spec = DatasetSpec(str(dataset_path.root), dataset_format, dataset_path)
        ds = dataset_path
    else:
        spec = DatasetSpec(str(dataset_path), dataset_format)
        ds = spec.open()
    if not isinstance(detections, DetectionSource):
        detections = DetectionSource(str(detections))
    out = Path(out_dir)
    record = {"schema": RUN_SCHEMA, "schema_version": RUN_SCHEMA_VERSION,
              "dataset": _dataset_identity(dataset_path, spec),
              "detections": _source_identity(detections),
              "flow_source": _resolved_if_folder(flow_source), "config": asdict(cfg)}
    finished = sorted((out / "final").glob("*.npz"))
    changed = settings_changes(out / "config.json", record, _upgrade) if finished else []
    if changed != []:  # resuming with other settings would mix two runs' pseudo-labels
        why = (f"other settings ({', '.join(changed)}) than {out / 'config.json'} records"
               if changed else "settings lost: config.json is missing or unreadable")
        n = f"{len(finished)} sequence{'s' if len(finished) != 1 else ''}"
        raise ConfigError(f"{out}: holds {n} pseudo-labelled with {why}; use another output "
                          "folder or remove this one")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "config.json", record)
    ids = list(sequences) if sequences is not None else ds.sequence_ids()
    todo = [s for s in ids if not (out / "final" / f"{s}.npz").exists()]
    plot_id = (todo[0] if todo else None) if plot_sequence == "first" else plot_sequence
    jobs = [Job(spec, s, detections, flow_source, str(out), cfg, plot=s == plot_id,
                exports=tuple(exports)) for s in todo]
    bad = set(exports) - set(EXPORTS)
    if bad:
        raise ConfigError(f"unknown export formats {sorted(bad)}; known: {EXPORTS}")
    done: list[dict] = []
    if workers <= 1 or len(jobs) <= 1:
        for j in jobs:
            done.append(process_sequence(j))
            if progress:
                progress(done[-1])
    else:
        _run_pool(jobs, workers, done, progress)
    if "pcdet" in exports:
        merge_pcdet_parts(out)
    return done


def _resolved_if_folder(path: str) -> str:
    return str(Path(path).resolve()) if Path(path).is_dir() else path


def _dataset_identity(dataset_path, spec: DatasetSpec) -> str:
    """A dataset folder's resolved path; for an open dataset object, its type and folder."""
    if isinstance(dataset_path, Dataset):
        where = getattr(dataset_path, "dir", dataset_path.root)
        return f"{type(dataset_path).__qualname__}:{_resolved_if_folder(str(where))}"
    return str(Path(spec.path).resolve())


def _source_identity(detections: DetectionSource) -> dict:
    """The detection source as ``config.json`` records it: its settings with the path resolved
    (the device left out: where a model ran does not change what a resume may add to), plus
    what the files came from: a model's identity (:func:`fast3d.artifacts.model_identity`), or
    the ``detect.json`` of a folder written by ``fast3d detect``."""
    import json

    from ..artifacts import model_identity
    rec = asdict(replace(detections, path=str(Path(detections.path).resolve())))
    rec.pop("device")
    if detections.format == "model":
        rec["identity"] = model_identity(detections.path)
    else:
        try:  # fast3d.detection.infer.SETTINGS_FILE (not imported here: it pulls in torch)
            rec["identity"] = json.loads((Path(detections.path) / "detect.json").read_text())
        except (OSError, ValueError):
            rec["identity"] = None
    return rec


def _upgrade(old: dict) -> dict:
    """A ``config.json`` of older code in today's layout: the detection source without its
    device and with the TTA fields' defaults and no identity, the dataset path resolved, the
    pipeline settings added since at what the older code did."""
    old = dict(old)
    det = old.get("detections")
    if isinstance(det, dict):
        det = {"tta_vertical": True, "tta_horizontal_classes": [], "tta_merge": "nms",
               "tta_min_score": 0.8, "identity": None, **det}
        det.pop("device", None)
        if isinstance(det.get("path"), str):
            det["path"] = str(Path(det["path"]).resolve())
        old["detections"] = det
    if isinstance(old.get("dataset"), str) and ":" not in old["dataset"]:
        old["dataset"] = str(Path(old["dataset"]).resolve())
    if isinstance(old.get("config"), dict):
        old["config"] = with_implied(old["config"]) or old["config"]
    return old


def _run_pool(jobs, workers, done, progress) -> None:
    import multiprocessing as mp
    # numba's OpenMP layer makes fork() from this process unsafe: start workers from a clean server
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), initializer=_init_worker,
                             mp_context=mp.get_context(method)) as ex:
        futs = [ex.submit(process_sequence, j) for j in jobs]
        for f in as_completed(futs):
            done.append(f.result())
            if progress:
                progress(done[-1])


def read_stage_labels(out_dir: str | Path, stages: tuple[str, ...] = ALL_STAGES,
                      sequences: list[str] | None = None):
    """Read back ``{stage: [per-frame Boxes of all sequences, in order]}`` and the ground truth
    (``None`` if absent), for the sequences that have a final file."""
    out = Path(out_dir)
    ids = sequences or sorted(p.stem for p in (out / "final").glob("*.npz"))
    labels = {st: [] for st in stages if all((out / st / f"{s}.npz").exists() for s in ids)}
    gt: list[Boxes] | None = []
    for s in ids:
        for st in labels:
            labels[st] += read_sequence_boxes(out / st / f"{s}.npz")[1]
        g = out / "ground_truth" / f"{s}.npz"
        if gt is not None and g.exists():
            gt += read_sequence_boxes(g)[1]
        else:
            gt = None
    return labels, gt, ids


__all__ = ["DatasetSpec", "Job", "process_sequence", "pseudo_label_dataset", "read_stage_labels"]
