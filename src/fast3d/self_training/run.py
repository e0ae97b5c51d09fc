"""The main job, ``fast3d run``: from nothing to the paper's tables on the embedded benchmark (Sec. 4).

Stages (each ``<out>/<stage>/`` with a ``done.json`` marker, see :mod:`.stages`)::

    data/<split>                      simulate source train/val, target train/val
    flow/<estimator>/flows            scene flow of the target training sequences (shared; a
                                      fast3d.flow.io folder, as `fast3d flow` writes)
    <head>/so/train, so/eval          source-only model, scored on target val (lower bound)
    <head>/so/calibrate               its score calibration, fitted on the labelled source val split
    <head>/so/detect_tta|detect_1x    its detections on target train (shared by cycle 1;
                                      detect_tta_xy[_<classes>]: TTA without vertical
                                      scaling, for every class or those named; a _tightest
                                      suffix: the tightest merge), merged from
    <head>/so/passes/1, <s>_<xyz|xy>  its forward passes at each test-time scale (all scores;
                                      each run once for every variant that uses it)
    <head>/<method>/cycle<k>/labels   pseudo-labels at every stage (+ quality vs GT, report only)
    <head>/<method>/cycle<k>/train    re-trained from the previous model (4 epochs, AdamW peak 1e-3)
    <head>/<method>/cycle<k>/eval     scored on target val
    <head>/<method>/cycle<k>/detect   detections of the cycle's model for the next cycle
    <head>/fs/*, <head>/sn/*          fully supervised (upper bound) and SN baselines
    report/                           report.md, results.json, plots

Target labels are read only by the ``eval`` stages and the report's pseudo-label quality.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from ..errors import Fast3DError
from .config import MethodConfig, RunConfig, config_to_dict
from .loop import self_train
from .scoring import detection_metrics, stage_quality
from .stages import StageStore
from .summary import machine, run_notes
from . import steps as S

SPLITS = ("source_train", "source_val", "target_train", "target_val")


def _same_method(old: dict, new: dict | None) -> bool:
    """Whether a method of a finished run is unchanged; a key the folder's config lacks (a
    setting added to :class:`MethodConfig` since) matches only where the new value is what the
    older code did (:data:`IMPLIED`); any other missing key is a change."""
    return new is not None and set(old) <= set(new) and all(
        old.get(k) == v if k in old else k in IMPLIED and v == IMPLIED[k] for k, v in new.items())


#: MethodConfig settings added after run folders were written -> the value the code before them
#: behaved as (``tta_cycles`` is absent: before it, TTA ran in every cycle, not the default)
IMPLIED = {"epochs_per_cycle": None, "max_cycles": None, "tta_vertical": True,
           "tta_horizontal_classes": [], "tta_merge": "nms", "smooth_window": None,
           "square_classes": None}


def _tta_kind(method: MethodConfig) -> str:
    """Name of a method's source-model detection stage: ``tta``, ``tta_xy`` (every class scaled
    in x and y only), ``tta_xy_<classes>`` (those classes only) or ``1x`` (no TTA); with the
    ``tightest`` merge, ``_tightest`` appended."""
    if not method.tta:
        return "1x"
    if not method.tta_vertical:
        kind = "tta_xy"
    elif method.tta_horizontal_classes:
        kind = "tta_xy_" + "_".join(sorted(c.lower() for c in method.tta_horizontal_classes))
    else:
        kind = "tta"
    return kind + ("_tightest" if method.tta_merge == "tightest" else "")


def pass_name(scale: float, vertical: bool) -> str:
    """Folder name of a test-time pass under ``<head>/so/passes``: ``1`` (unscaled; the same
    for either scaling) or ``<scale>_xyz`` / ``<scale>_xy`` (``repr`` of the scale, so two scales
    never share a name)."""
    if scale == 1.0:
        return "1"
    return f"{float(scale)!r}_{'xyz' if vertical else 'xy'}"


def _tta_args(method: MethodConfig) -> dict:
    return {"vertical": method.tta_vertical,
            "horizontal_classes": tuple(method.tta_horizontal_classes), "merge": method.tta_merge}


def _adds_methods(old, new) -> bool:
    """``methods`` of a finished run may grow: each method it ran is still there unchanged (its
    stages live under ``<head>/<slug of its name>/``, so new names only add stages)."""
    by_name = {m.get("name"): m for m in new or []}
    return all(_same_method(m, by_name.get(m.get("name"))) for m in old or [])


def _same_pseudo_labeling(old, new) -> bool:
    """``pseudo_labeling`` of a finished run is unchanged: equal to the new one once the settings
    added since are filled in with what the older code did
    (:data:`fast3d.pseudo_labeling.pipeline.IMPLIED`)."""
    from ..pseudo_labeling.pipeline import with_implied
    filled = with_implied(old)
    return filled is not None and filled == new


#: run-config keys whose change leaves every finished stage valid (it adds stages, or rows of the
#: report), so a finished run folder can be extended, e.g. by the baselines and ablations added to
#: a run that has FAST3D: key -> (old, new) -> ok
EXTENDS = {"methods": _adds_methods,
           "pseudo_labeling": _same_pseudo_labeling,
           "statistical_normalization": lambda old, new: True,
           "statistical_normalization_model": lambda old, new: old is None,  # import_stage checks
           "fully_supervised": lambda old, new: True,
           "bev_frames": lambda old, new: True}


def _require() -> None:
    """Fail with one line if a package the run needs is not part of this install."""
    import importlib
    need = {"fast3d.simulator": "simulate_dataset", "fast3d.detection": "train_detector",
            "fast3d.flow.interface": "make_estimator",
            "fast3d.pseudo_labeling.pipeline": "PseudoLabelConfig",
            "fast3d.refinement": "refine", "fast3d.evaluation.waymo": "waymo_metrics"}
    missing = []
    for mod, name in need.items():
        try:
            if not hasattr(importlib.import_module(mod), name):
                missing.append(f"{mod}.{name}")
        except ImportError as exc:
            missing.append(f"{mod} ({exc})")
    if missing:
        raise Fast3DError("fast3d run needs parts missing from this install: " + "; ".join(missing))


def _simulate(preset: str, out: Path, sequences: int, frames: int, seed: int,
              progress: bool = True, workers: int = 1) -> Path:
    """Simulate a split (the simulator keeps the frames of an interrupted call and resumes)."""
    from tqdm import tqdm

    from ..simulator import simulate_dataset
    with tqdm(total=sequences * frames, desc=f"simulate {out.parent.name}", unit="frame",
              leave=False, disable=not progress) as bar:
        return Path(simulate_dataset(preset, out, sequences=sequences, frames=frames, seed=seed,
                                     progress=bar.update, workers=workers))


def _usable_cores() -> int:
    """The CPU cores this process may run on (a container's share, not the host's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def _open(path: Path):
    from ..data import open_dataset
    return open_dataset(path)


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_")


class Run:
    """One run folder. ``log`` receives progress lines; ``progress`` enables tqdm bars."""

    def __init__(self, cfg: RunConfig, out: Path, log: Callable[[str], None] = print,
                 progress: bool = True):
        self.cfg, self.out, self.progress = cfg, Path(out), progress
        self.log = lambda m: log(f"{time.strftime('%H:%M:%S')} {m}")
        self.store = StageStore(self.out, self.log)
        self._datasets: dict = {}
        self.workers = cfg.workers or _usable_cores()

    # ------------------------------------------------------------------ data
    def split(self, name: str):
        if name not in self._datasets:
            res = self.store.result(f"data/{name}")
            if res is None:
                raise Fast3DError(f"{self.out}: data split {name} has not been simulated")
            ds = _open(self.out / res["path"])
            self._datasets[name] = [ds.sequence(s) for s in ds.sequence_ids()]
        return self._datasets[name]

    def simulate(self) -> None:
        sim = self.cfg.simulation
        counts = {"source_train": sim.source_train_sequences, "source_val": sim.source_val_sequences,
                  "target_train": sim.target_train_sequences, "target_val": sim.target_val_sequences}
        for k, name in enumerate(SPLITS):
            if counts[name] == 0:
                continue
            preset = sim.source_preset if name.startswith("source") else sim.target_preset

            frames = sim.frames
            if name.startswith("source") and sim.source_frames is not None:
                frames = sim.source_frames

            def work(d: Path, name=name, preset=preset, k=k, frames=frames):
                # (at least 4 sequences per worker process: one costs about 2 s to start,
                # imports and compiled kernels. Measured in session 28, the 2 target validation
                # sequences took 5.0 s in two processes and 3.2 s in one; the 32 source
                # sequences 16.6 s against 29.0 s)
                workers = max(1, min(self.workers, counts[name] // 4))
                path = _simulate(preset, d / "dataset", counts[name], frames,
                                 sim.seed * 100 + k, self.progress, workers)
                return {"path": str(path.relative_to(self.out)), "sequences": counts[name],
                        "frames": frames, "preset": preset}
            self.store.run(f"data/{name}", work)

    def samples(self, split: str, labels=None):
        """``(Frame, Boxes)`` of a split: its ground truth, or ``labels[s][i]``."""
        seqs = self.split(split)

        def gen():
            for s, seq in enumerate(seqs):
                for i in range(len(seq)):
                    f = seq.frame(i)
                    yield f, (f.boxes if labels is None else labels[s][i])
        return gen()

    def gt(self, split: str) -> list[list]:
        """Ground truth of a split, per sequence, per frame (read once)."""
        key = "gt/" + split
        if key not in self._datasets:
            self._datasets[key] = [[seq.frame(i).boxes for i in range(len(seq))]
                                   for seq in self.split(split)]
        return self._datasets[key]

    # ------------------------------------------------------------------ model steps
    def train_cfg(self, head: str):
        from ..detection import load_config, with_head
        cfg = with_head(load_config(self.cfg.detector_preset), head)
        if self.cfg.source_epochs is not None:
            cfg = replace(cfg, epochs=self.cfg.source_epochs)
        return replace(cfg, seed=self.cfg.seed)

    def train_stage(self, name: str, samples, cfg, init_from: Path | None = None) -> Path:
        res = self.store.run(name, lambda d: {"model": str(S.train(
            samples, cfg, d / "model", self.cfg.device, init_from, self.progress).relative_to(self.out))})
        return self.out / res["model"]

    def import_stage(self, name: str, source: str, head: str) -> Path:
        """Copy a trained model's run folder (config, checkpoint, log) into ``<name>/model``."""
        def work(d: Path):
            import shutil

            from ..detection.checkpoint import CHECKPOINT, CONFIG, LOG, load_checkpoint, read_run_config
            src = Path(source)
            cfg = read_run_config(src)  # one-line DataError when it is not a run folder
            load_checkpoint(src)
            if cfg.detector.head != head:
                raise Fast3DError(f"{src}: a {cfg.detector.head}-head model, the run's detector is {head}")
            dst = d / "model"
            dst.mkdir(parents=True, exist_ok=True)
            for f in (CONFIG, CHECKPOINT, LOG):
                if (src / f).is_file():
                    shutil.copyfile(src / f, dst / f)
            return {"model": str(dst.relative_to(self.out)), "imported_from": str(src.resolve())}
        res = self.store.run(name, work)
        # a stage finished earlier may hold another model (e.g. an SN trained in the run before
        # the config named one to import): its results would be that model's
        if Path(res.get("imported_from", "")) != Path(source).resolve():
            raise Fast3DError(f"{self.out / name}: holds a model not imported from {source}; "
                              f"remove that folder (and its eval) or use a new --out")
        return self.out / res["model"]

    def eval_stage(self, name: str, model: Path) -> dict:
        from ..detection import load_detector

        def work(d: Path):
            seqs = self.split("target_val")
            S.detect_split(load_detector(model, self.cfg.device), seqs, d / "detections", None, self.progress)
            pred = [b for per in S.read_box_folder(d / "detections", [q.sequence_id for q in seqs]) for b in per]
            gt = [b for per in self.gt("target_val") for b in per]
            return {"metrics": detection_metrics(gt, pred, self.cfg.eval_fov_deg)}
        return self.store.run(name, work)["metrics"]

    def _detector(self, model: Path, calibrated: bool = True):
        from ..detection import load_detector
        return load_detector(model, self.cfg.device, calibrated=calibrated)

    def detect_stage(self, name: str, model: Path, tta: bool, fit_labels: Path | None = None,
                     vertical: bool = True, horizontal_classes: tuple[str, ...] = (),
                     merge: str = "nms", shared_passes: bool = False) -> Path:
        """Detections of the target training split (``vertical``, ``horizontal_classes``,
        ``merge``: those of :class:`TTAConfig`); with ``fit_labels`` (the folder of the pseudo-labels ``model``
        was re-trained on) the model's calibration is refitted on them first
        (:func:`.steps.self_calibrate`). With ``shared_passes`` (the source model's detections,
        which every method's cycle 1 starts from) each forward pass is a stage of its own,
        ``<name's folder>/passes/1`` or ``passes/<scale>_<xyz|xy>``, that every TTA variant of
        the run merges from, so a pass two variants share runs once (the same boxes as one
        :func:`~fast3d.detection.detect_tta` stage)."""
        from ..detection import TTAConfig
        # keep every score: the pseudo-labelling thresholds at 0.8 itself (Sec. 3.1)
        tcfg = (TTAConfig(score_threshold=0.0, vertical=vertical,
                          horizontal_classes=tuple(horizontal_classes), merge=merge,
                          tight_min_score=self.cfg.pseudo_labeling.score_threshold) if tta
                else TTAConfig(scales=(1.0,), score_threshold=0.0))
        seqs = self.split("target_train")
        if shared_passes and fit_labels is None:
            return self._merged_stage(name, model, tcfg, seqs)

        def work(d: Path):
            det = self._detector(model, calibrated=fit_labels is None)
            if fit_labels is None:
                return S.detect_split(det, seqs, d / "detections", tcfg, self.progress)
            res = S.detect_split(det, seqs, d / "raw", tcfg, self.progress)
            cal = S.self_calibrate(model, d / "raw", fit_labels, [q.sequence_id for q in seqs],
                                   d / "detections")
            self.log(f"[{name}] calibration refitted on the model's pseudo-labels: {cal['refit']}"
                     + (f" (inherited: {cal['inherited']})" if cal["inherited"] else ""))
            return {**res, "calibration": cal}
        self.store.run(name, work)
        return self.out / name / "detections"

    def _merged_stage(self, name: str, model: Path, tcfg, seqs) -> Path:
        """:meth:`detect_stage` from shared pass stages (a finished ``name`` is kept as it is)."""
        from ..detection import tta_passes
        folder = name.rsplit("/", 1)[0]
        done = self.store.result(name)
        if done is not None:
            for p in done.get("passes", []):  # their time counts in the run's stage timings
                self.store.result(f"{folder}/passes/{p}")
            self.store.run(name, lambda d: {})  # logs that it is done
            return self.out / name / "detections"
        detector = functools.cache(lambda: self._detector(model))  # loaded once, if a pass runs
        dirs = []
        for s, v in tta_passes(tcfg):
            pname = f"{folder}/passes/{pass_name(s, v)}"
            self.store.run(pname, lambda d, s=s, v=v: {
                "scale": s, "vertical": v,
                **S.pass_split(detector(), seqs, d / "detections", s, v, self.progress)})
            dirs.append(self.out / pname / "detections")
        self.store.run(name, lambda d: {**S.merge_split(dirs, seqs, d / "detections", tcfg),
                                        "passes": [p.parent.name for p in dirs]})
        return self.out / name / "detections"

    def flow_dir(self, estimator: str) -> Path:
        from ..flow.interface import make_estimator
        name = f"flow/{estimator}"
        self.store.run(name, lambda d: S.flow_split(make_estimator(estimator), self.split("target_train"),
                                                    d / "flows", self.progress, name=estimator,
                                                    workers=self.workers))
        return self.out / name / "flows"

    def labels_stage(self, name: str, det_dir: Path, method: MethodConfig):
        seqs = self.split("target_train")
        ids = [q.sequence_id for q in seqs]
        final = S.final_stage(method, self.cfg.self_training.label_stage)

        def work(d: Path):
            pl_cfg = self.cfg.pseudo_labeling
            flow_dir = self.flow_dir(method.flow) if method.labels != "naive" else None
            dets = S.read_box_folder(det_dir, ids)
            stages_all: dict[str, list] = {}
            for s, seq in enumerate(seqs):  # deterministic: a rerun rewrites the same files
                frames = S.frames_of(seq)
                flows = S.read_split_flows(flow_dir, seq, frames) if flow_dir else [None] * len(frames)
                for st, per in S.pseudo_labels(frames, dets[s], flows, method, pl_cfg).items():
                    S.write_box_folder(d / st, seq.sequence_id, per)
                    stages_all.setdefault(st, []).append(per)
            return {"final_stage": final, "stages": list(stages_all),
                    "counts": {st: sum(len(b) for per in v for b in per) for st, v in stages_all.items()}}
        res = self.store.run(name, work)
        return S.read_box_folder(self.out / name / res["final_stage"], ids), res

    def quality(self, name: str, stages: list[str]) -> dict:
        """Pseudo-label quality of a labels stage against the target training GT (report only)."""
        ids = [q.sequence_id for q in self.split("target_train")]
        per = {st: S.read_box_folder(self.out / name / st, ids) for st in stages}
        return stage_quality(self.gt("target_train"), per)

    # ------------------------------------------------------------------ methods
    def self_training(self, head: str, method: MethodConfig, so_model: Path) -> dict:
        st = method.loop_config(self.cfg.self_training)
        base = f"{head}/{_slug(method.name)}"
        quality: dict = {}

        def make_labels(model: Path, cycle: int):
            if cycle == 1:
                det = self.detect_stage(f"{head}/so/detect_{_tta_kind(method)}", model,
                                        method.tta, shared_passes=True, **_tta_args(method))
            else:
                prev = f"{base}/cycle{cycle - 1}/labels"
                fit = (self.out / prev / self.store.result(prev)["final_stage"]
                       if st.recalibrate else None)
                det = self.detect_stage(f"{base}/cycle{cycle}/detect", model,
                                        method.tta and method.tta_cycles == "all", fit,
                                        **_tta_args(method))
            labels, res = self.labels_stage(f"{base}/cycle{cycle}/labels", det, method)
            stages = res.get("stages") or list(res.get("quality", {}))
            quality[f"cycle{cycle}"] = self.quality(f"{base}/cycle{cycle}/labels", stages)
            return labels

        def train(model: Path, labels, cycle: int):
            cfg = S.retrain_config(so_model, st.epochs_per_cycle, st.lr, self.cfg.seed + cycle,
                                   st.refit_size_prior)
            samples = self.samples("target_train", labels)
            return self.train_stage(f"{base}/cycle{cycle}/train", samples, cfg, init_from=model)

        def evaluate(model: Path, cycle: int):
            return self.eval_stage(f"{base}/cycle{cycle}/eval", model)

        def on_cycle(rec):
            self.log(f"[{base}] cycle {rec.cycle}: {rec.num_labels} pseudo-labels, Vehicle AP_3D@0.7 "
                     f"{_fmt(rec.metrics, 'Vehicle')}")
        res = self_train(so_model, make_labels, train, evaluate, st, on_cycle)
        cycles = [{"cycle": c.cycle, "metrics": c.metrics, "agreement": c.agreement,
                   "num_labels": c.num_labels, "model": str(Path(c.model).relative_to(self.out))}
                  for c in res.cycles]
        if not res.cycles:
            self.log(f"[{base}] no cycle trained: {res.stop_reason}")
        final = res.cycles[-1].metrics if res.cycles else self.eval_stage(f"{head}/so/eval", so_model)
        return {"metrics": final, "cycles": cycles, "stop_reason": res.stop_reason,
                "pseudo_label_quality": quality}

    def statistical_normalization(self, head: str) -> dict:
        if self.cfg.statistical_normalization_model:
            source = self.cfg.statistical_normalization_model
            model = self.import_stage(f"{head}/sn/train", source, head)
            return {"metrics": self.eval_stage(f"{head}/sn/eval", model), "imported_from": source}
        from ..baselines import mean_sizes, normalize_frame, size_deltas
        src = mean_sizes(b for per in self.gt("source_train") for b in per)
        tgt = mean_sizes(b for per in self.gt("target_train") for b in per)  # target statistics (weak)
        deltas = size_deltas(src, tgt)
        gen = self.samples("source_train")

        def normalized():
            for f, _ in gen:
                g = normalize_frame(f, deltas)
                yield g, g.boxes
        samples = normalized()
        model = self.train_stage(f"{head}/sn/train", samples, self.train_cfg(head))
        return {"metrics": self.eval_stage(f"{head}/sn/eval", model),
                "size_deltas": {k: [round(float(x), 3) for x in v] for k, v in deltas.items()}}

    def detector(self, head: str) -> dict:
        cfg = self.train_cfg(head)
        if self.cfg.source_model:
            so = self.import_stage(f"{head}/so/train", self.cfg.source_model, head)
        else:
            samples = self.samples("source_train")
            so = self.train_stage(f"{head}/so/train", samples, cfg)
        if self.cfg.calibrate and self.cfg.simulation.source_val_sequences:
            self.calibrate_stage(f"{head}/so/calibrate", so)
        methods: dict = {"SO": {"metrics": self.eval_stage(f"{head}/so/eval", so)}}
        out = {"methods": methods, "source_val": None}
        if self.cfg.simulation.source_val_sequences:
            out["source_val"] = self._source_val(head, so)
        self.log(f"[{head}] SO: Vehicle AP_3D@0.7 {_fmt(methods['SO']['metrics'], 'Vehicle')}")
        for m in self.cfg.methods:
            methods[m.name] = self.self_training(head, m, so)
        if self.cfg.fully_supervised:
            samples = self.samples("target_train")
            if self.cfg.fully_supervised_model:
                fs = self.import_stage(f"{head}/fs/train", self.cfg.fully_supervised_model, head)
            else:
                fs_cfg = cfg if self.cfg.fully_supervised_epochs is None else \
                    replace(cfg, epochs=self.cfg.fully_supervised_epochs)
                fs = self.train_stage(f"{head}/fs/train", samples, fs_cfg)
            methods["FS"] = {"metrics": self.eval_stage(f"{head}/fs/eval", fs)}
            self.log(f"[{head}] FS: Vehicle AP_3D@0.7 {_fmt(methods['FS']['metrics'], 'Vehicle')}")
        if self.cfg.statistical_normalization:
            methods["SN"] = self.statistical_normalization(head)
        return out

    def calibrate_stage(self, name: str, model: Path) -> dict:
        """Fit the source model's score calibration on the labelled source validation split
        (:mod:`fast3d.detection.calibration`); later detections of the model use it."""
        from ..detection import calibrate_run

        def work(d: Path):
            samples = self.samples("source_val")
            cal = calibrate_run(model, samples, device=self.cfg.device)
            return {"params": {k: list(v) for k, v in cal.params.items()},
                    "counts": {k: list(v) for k, v in cal.counts.items()}}
        return self.store.run(name, work)

    def _source_val(self, head: str, model: Path) -> dict:
        from ..detection import load_detector

        def work(d: Path):
            seqs = self.split("source_val")
            S.detect_split(load_detector(model, self.cfg.device), seqs, d / "detections", None, self.progress)
            pred = [b for per in S.read_box_folder(d / "detections", [q.sequence_id for q in seqs]) for b in per]
            gt = [b for per in self.gt("source_val") for b in per]
            return {"metrics": detection_metrics(gt, pred, self.cfg.eval_fov_deg)}
        return self.store.run(f"{head}/so/source_eval", work)["metrics"]


def _fmt(metrics: dict, cls: str) -> str:
    from .report import ap
    v = ap(metrics, "AP_3D", "strict", cls)
    return "-" if v is None else f"{v:.1f}"


def run_main(cfg: RunConfig, out: str | Path, log: Callable[[str], None] = print,
             progress: bool = True) -> Path:
    """Run (or resume) the main job in ``out``; returns the path of ``report/report.md``."""
    from .report import write_report
    _require()
    t0 = time.perf_counter()
    run = Run(cfg, Path(out), log, progress)
    # where it runs does not change what it computes: the device and the number of
    # processes may differ on resume
    extended = run.store.check_config(config_to_dict(cfg), ignore=("device", "workers"), extends=EXTENDS)
    if extended:
        run.log(f"the run folder's config differs in {extended} only by additions (methods, "
                f"rows, or settings added since that keep what it did): finished stages are kept")
    run.log(f"fast3d run: preset {cfg.preset}, output {run.out}")
    run.simulate()
    results = {"preset": cfg.preset, "detectors": {}, "notes": [], "machine": machine()}
    for head in cfg.detector_heads:
        results["detectors"][head] = run.detector(head)
    results["timings_s"] = dict(run.store.timings)
    results["total_seconds"] = time.perf_counter() - t0
    results["notes"] += run_notes(cfg, results["total_seconds"])
    report = write_report(results, run.out / "report", bev=_bev(run, cfg))
    run.log(f"report: {report}")
    return report


def _bev(run: Run, cfg: RunConfig) -> dict | None:
    """Middle frame of the first target training sequence: points, GT, FAST3D cycle-1 labels."""
    head = cfg.detector_heads[0]
    res = run.store.result(f"{head}/fast3d/cycle1/labels")
    if res is None:
        return None
    seq = run.split("target_train")[0]
    i = len(seq) // 2
    frame = seq.frame(i)
    labels = S.read_box_folder(run.out / f"{head}/fast3d/cycle1/labels" / res["final_stage"],
                               [seq.sequence_id])[0][i]
    return {"points": frame.xyz[::2], "gt": frame.boxes.boxes if frame.boxes is not None else [],
            "labels": labels.boxes, "title": f"{frame.frame_id}: FAST3D pseudo-labels (cycle 1) vs GT"}


