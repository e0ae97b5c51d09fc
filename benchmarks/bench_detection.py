"""Benchmark of the built-in detectors (issue 6): source model accuracy, domain gap, TTA, speed.

Steps (each reuses what an earlier run left in ``--work``):

1. simulate ``kitti-like`` (source) and ``waymo-like`` (target) train/val datasets if absent;
2. train source-only (SO) models on kitti-like train (each ``--heads``), a fully supervised
   (FS) center model on waymo-like train and, with ``--models SN``, a statistically normalised
   (SN) center model (kitti-like train, objects resized to waymo-like train's mean sizes);
3. detect kitti-like val and waymo-like val (SO, SO + three-scale TTA, FS), timing each;
   (source-only models first get their score calibration fitted on held-out labelled source
   frames, ``kitti-like-calib``; the "raw scores" row repeats TTA without it);
4. score with :func:`fast3d.evaluation.evaluate_sequences` (Waymo protocol, front view +-45 deg,
   0-75 m, LEVEL_1) and the Vehicle recall at IoU_3D 0.7 among detections with score >= 0.8
   (with and without TTA, Sec. 3.1).

Usage::

    .venv/bin/python benchmarks/bench_detection.py --work /tmp/bench_det --preset quick \
        --heads center anchor --threads 1
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from fast3d.data import open_dataset
from fast3d.detection import (DatasetSamples, TTAConfig, calibrate_run, detect_tta, load_calibration,
                              load_config, load_detector, train_detector, with_head)
from fast3d.detection.voxelize import in_fov
from fast3d.evaluation import evaluate_sequences
from fast3d.geometry import iou_3d

#: (preset, split) -> sequences, frames, seed. Training sets: many short sequences (x 10 frames)
#: rather than few long ones (8 x 25 until 2026-12-12 13:20): consecutive frames of a sequence
#: are nearly the same scene, and the held-out sets never share a seed with them. The source
#: (kitti-like) training set has 96 sequences since session 12 (48 before): twice the source
#: frames at the same optimiser steps raised kitti-like val AP_3D by about 8 points for vehicles
#: and pedestrians (benchmarks/results/detection.md, session 11), hence the source models'
#: half epochs (:data:`SOURCE_EPOCH_FACTOR`). Seed 300's first 48 sequences are the old set.
#: ``kitti-like calib``: held-out labelled source frames the source models' scores are
#: calibrated on (never evaluated on; calibration does not change which boxes exist, only what
#: the 0.8 threshold keeps).
SPLITS = {("kitti-like", "train"): (96, 10, 300), ("kitti-like", "val"): (3, 20, 200),
          ("kitti-like", "calib"): (4, 10, 250),
          ("waymo-like", "train"): (48, 10, 300), ("waymo-like", "val"): (3, 20, 200)}
#: source-only and SN models train this fraction of the epochs (``--epochs`` or the preset's), FS
#: all of them: as many optimiser steps as those epochs over 48 x 10 frames
SOURCE_EPOCH_FACTOR = 0.5


def _check_size(path: Path, seqs: int, frames: int, seed: int) -> None:
    """Refuse a dataset left by an earlier run with another size (it would be scored silently)."""
    meta = json.loads((path / "dataset.json").read_text())
    got = (len(meta.get("sequences", [])), meta.get("frames_per_sequence"), meta.get("seed"))
    if got != (seqs, frames, seed):
        raise SystemExit(f"{path / 'dataset.json'}: {got[0]} sequences x {got[1]} frames, seed "
                         f"{got[2]}; this benchmark needs {seqs} x {frames}, seed {seed} "
                         "(use another --work: its runs/ were trained on that data)")


def simulate(work: Path, splits=tuple(SPLITS)) -> dict[str, Path]:
    """The benchmark's datasets ``splits`` under ``work``, simulated where absent."""
    from fast3d.simulator import simulate_dataset
    out = {}
    for preset, split in splits:
        seqs, frames, seed = SPLITS[preset, split]
        path = work / f"{preset}-{split}"
        if not (path / "dataset.json").is_file():
            simulate_dataset(preset, path, sequences=seqs, frames=frames, seed=seed)
        _check_size(path, seqs, frames, seed)
        out[f"{preset}-{split}"] = path
    return out


def load_gt(path: Path) -> tuple[dict, dict]:
    ds = open_dataset(path)
    frames, gt = {}, {}
    for sid in ds.sequence_ids():
        seq = ds.sequence(sid)
        frames[sid] = [seq.frame(i) for i in range(len(seq))]
        gt[sid] = [f.boxes for f in frames[sid]]
    return frames, gt


def run_detector(det, frames: dict, tta: TTAConfig | None) -> tuple[dict, float]:
    pred, n, t0 = {}, 0, time.perf_counter()
    for sid, fs in frames.items():
        out = []
        for i in range(0, len(fs), 4):
            batch = fs[i:i + 4]
            out.extend(det.detect(batch) if tta is None else detect_tta(det, batch, tta))
        pred[sid] = out
        n += len(fs)
    return pred, (time.perf_counter() - t0) / max(n, 1)


def vehicle_recall(gt: dict, pred: dict, score: float = 0.8, iou: float = 0.7,
                   fov: float = 45.0, max_range: float = 75.0) -> float:
    """Share of front-view Vehicle ground truth (with points) matched at IoU_3D >= ``iou`` by a
    detection of score >= ``score``."""
    hit = total = 0
    for sid in gt:
        for g, p in zip(gt[sid], pred[sid]):
            sel = (g.classes == "Vehicle") & (g.num_points != 0)
            sel &= in_fov(g.boxes[:, :2], fov) & (np.linalg.norm(g.boxes[:, :3], axis=1) < max_range)
            gb = g.boxes[sel]
            pb = p.boxes[(p.classes == "Vehicle") & (p.scores >= score)]
            total += len(gb)
            if len(gb) and len(pb):
                hit += int((iou_3d(gb, pb).max(1) >= iou).sum())
    return hit / max(total, 1)


def ap_table(result: dict, box_type: str = "3d", iou_set: str = "strict") -> dict[str, float]:
    m = result["metrics"][box_type][iou_set]
    return {k.replace("/L1", ""): 100 * v["ap"] for k, v in m.items() if k.endswith("/L1")}


def _finished(cfg, out: Path) -> bool:
    """Whether ``out`` holds a completed run of ``cfg`` (anchors aside, resolved from labels)."""
    from fast3d.detection.checkpoint import load_checkpoint, read_run_config
    if not (out / "checkpoint.pt").is_file():
        return False
    saved = read_run_config(out)
    saved = replace(saved, detector=replace(saved.detector, anchor_sizes=cfg.detector.anchor_sizes,
                                            anchor_z=cfg.detector.anchor_z))
    return saved == cfg and load_checkpoint(out)["epoch"] >= cfg.epochs + cfg.refiner_epochs


def sn_samples(source: Path, target: Path):
    """Statistical normalisation (Table 3's weakly supervised baseline): source frames whose
    labelled objects are resized to the target's mean sizes (target label statistics)."""
    from fast3d.baselines import mean_sizes, normalize_frame, size_deltas
    src, tgt = DatasetSamples(source), DatasetSamples(target)
    deltas = size_deltas(mean_sizes(b for _, b in src), mean_sizes(b for _, b in tgt))
    print("SN size deltas (l, w, h m): " + ", ".join(
        f"{k} {np.round(v, 3).tolist()}" for k, v in deltas.items()), flush=True)
    for f, _ in src:
        g = normalize_frame(f, deltas)
        yield g, g.boxes


def train(data: Path | tuple[Path, Path], cfg, out: Path, device: str) -> dict:
    t0 = time.perf_counter()
    if not _finished(cfg, out):  # trained by an earlier call (or `fast3d train`): reuse it
        samples = sn_samples(*data) if isinstance(data, tuple) else DatasetSamples(data)
        train_detector(samples, cfg, out, device=device, progress=False)
    hist = json.loads((out / "train_log.json").read_text())["history"]
    return {"wall_s": time.perf_counter() - t0, "epochs": len(hist),
            "frames_per_s": float(np.mean([h["frames_per_s"] for h in hist])),
            "final_loss": hist[-1]["total"]}


def speed(data: Path, preset: str, heads: list[str], threads: list[int], device: str,
          work: Path) -> list[dict]:
    """Training frames/s (one epoch on 48 frames), inference and TTA s/frame, CPU time, peak RSS."""
    samples = list(DatasetSamples(data, every=4))[:48]
    frames = [f for f, _ in samples[:16]]
    out = []
    for head in heads:
        for n in threads:
            torch.set_num_threads(n)
            cfg = replace(with_head(load_config(preset), head), epochs=1)
            run = work / "speed" / f"{preset}-{head}-{n}"
            c0, w0 = time.process_time(), time.perf_counter()
            train_detector(samples, cfg, run, device=device, resume=False, progress=False)
            hist = json.loads((run / "train_log.json").read_text())["history"][-1]
            train_cpu = (time.process_time() - c0) / len(samples)
            det = load_detector(run, device=device)
            det.detect(frames[:2])  # warm-up
            c0, w0 = time.process_time(), time.perf_counter()
            _, spf = run_detector(det, {"s": frames}, None)
            infer_cpu = (time.process_time() - c0) / len(frames)
            _, tta_spf = run_detector(det, {"s": frames}, TTAConfig())
            out.append({"head": head, "threads": n, "train_frames_per_s": hist["frames_per_s"],
                        "train_cpu_s_per_frame": train_cpu, "infer_s_per_frame": spf,
                        "infer_cpu_s_per_frame": infer_cpu, "tta_s_per_frame": tta_spf,
                        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                        "load": subprocess.run(["uptime"], capture_output=True,
                                               text=True).stdout.strip()})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_det"))
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--heads", nargs="+", default=["center", "anchor"])
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--json", type=Path, help="write all figures here")
    ap.add_argument("--skip-fs", action="store_true",
                    help="source-only models only (no FS-center on waymo-like train)")
    ap.add_argument("--models", nargs="+", choices=["SO", "FS", "SN"], default=["SO", "FS"],
                    help="which models to train and score (SN: center head on kitti-like train "
                         "with objects resized to waymo-like train's mean sizes); one process "
                         "per model lets them train side by side")
    ap.add_argument("--no-calibration", action="store_true",
                    help="keep the source models' raw scores (no calibration on kitti-like-calib)")
    ap.add_argument("--speed-only", action="store_true",
                    help="only the speed table (1 and 2 threads), on kitti-like train frames")
    args = ap.parse_args()
    if args.speed_only:
        data = simulate(args.work, [("kitti-like", "train")])  # the only split it reads
        rows = speed(data["kitti-like-train"], args.preset, args.heads, [1, 2], args.device,
                     args.work)
        print("| head | threads | train frames/s | train CPU s/frame | infer s/frame | "
              "infer CPU s/frame | TTA s/frame | peak RSS MB | load |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['head']} | {r['threads']} | {r['train_frames_per_s']:.2f} | "
                  f"{r['train_cpu_s_per_frame']:.3f} | {r['infer_s_per_frame']:.3f} | "
                  f"{r['infer_cpu_s_per_frame']:.3f} | {r['tta_s_per_frame']:.3f} | "
                  f"{r['peak_rss_mb']:.0f} | {r['load']} |")
        if args.json:
            args.json.write_text(json.dumps(rows, indent=1))
        return
    torch.set_num_threads(args.threads)
    load = lambda: subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    data = simulate(args.work)
    frames_k, gt_k = load_gt(data["kitti-like-val"])
    frames_w, gt_w = load_gt(data["waymo-like-val"])
    rows, report = [], {"load_start": load(), "preset": args.preset, "threads": args.threads}
    cfg = load_config(args.preset)
    if args.epochs:
        cfg = replace(cfg, epochs=args.epochs)
    # the source split is larger: its models get fewer epochs for the same optimiser steps
    src_cfg = replace(cfg, epochs=max(1, round(cfg.epochs * SOURCE_EPOCH_FACTOR)))
    models = [(f"SO-{h}", data["kitti-like-train"], with_head(src_cfg, h)) for h in args.heads] \
        if "SO" in args.models else []
    if "FS" in args.models and not args.skip_fs:
        models.append(("FS-center", data["waymo-like-train"], with_head(cfg, "center")))
    if "SN" in args.models:
        models.append(("SN-center", (data["kitti-like-train"], data["waymo-like-train"]),
                       with_head(src_cfg, "center")))
    for name, split, c in models:
        run = args.work / "runs" / f"{args.preset}-{name}"
        report[name] = {"train": train(split, c, run, args.device), "load": load()}
        if name.startswith("SO") and not args.no_calibration:
            cal = calibrate_run(run, DatasetSamples(data["kitti-like-calib"]), device=args.device)
            report[name]["calibration"] = {k: list(v) for k, v in cal.params.items()}
        det = load_detector(run, device=args.device)
        evals = [("kitti-like val", frames_k, gt_k, None)] if name.startswith("SO") else []
        evals.append(("waymo-like val", frames_w, gt_w, None))
        if name.startswith("SO"):
            evals.append(("waymo-like val +TTA", frames_w, gt_w, TTAConfig()))
            if det.calibration is not None:
                evals.append(("waymo-like val +TTA, raw scores", frames_w, gt_w, TTAConfig()))
        for label, frames, gt, tta in evals:
            det.calibration = None if "raw scores" in label else load_calibration(run)
            pred, spf = run_detector(det, frames, tta)
            res = evaluate_sequences(gt, pred)
            rec = {"s_per_frame": spf, "ap3d_strict": ap_table(res), "ap3d_loose": ap_table(res, "3d", "loose"),
                   "vehicle_recall_0.7_at_0.8": vehicle_recall(gt, pred)}
            report[name][label] = rec
            rows.append((name, label, rec))
    report["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    report["load_end"] = load()
    cols = ["Vehicle/all", "Pedestrian/all", "Cyclist/all", "Vehicle/0-30", "Vehicle/30-50",
            "Vehicle/50-75"]
    print(f"preset {args.preset}, threads {args.threads}; load at start: {report['load_start']}")
    print("AP_3D strict (0.7 / 0.5 / 0.5) / loose (0.5 / 0.25 / 0.25), LEVEL_1, front view")
    print("| model | eval set | " + " | ".join(f"AP3D {c}" for c in cols)
          + " | Veh. recall@0.7, score>=0.8 | s/frame |")
    print("|---|---|" + "---|" * (len(cols) + 2))
    nan = float("nan")
    for name, label, rec in rows:
        aps = " | ".join(f"{rec['ap3d_strict'].get(c, nan):.1f} / {rec['ap3d_loose'].get(c, nan):.1f}"
                         for c in cols)
        print(f"| {name} | {label} | {aps} | {100 * rec['vehicle_recall_0.7_at_0.8']:.1f} | "
              f"{rec['s_per_frame']:.3f} |")
    for name, _, _ in models:
        t = report[name]["train"]
        print(f"train {name}: {t['epochs']} epochs, {t['frames_per_s']:.2f} frames/s, final loss "
              f"{t['final_loss']:.3f} ({report[name]['load']})")
    print(f"peak RSS {report['peak_rss_mb']:.0f} MB; load at end: {report['load_end']}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
