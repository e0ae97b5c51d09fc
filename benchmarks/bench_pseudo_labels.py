"""Benchmark of FAST3D's pseudo-label pipeline (Sec. 3.2-3.3): quality per stage and speed.

Goals (issue 8):
1. On Waymo-like simulated sequences, final pseudo-labels beat the thresholded detections
   (confidence >= 0.8) in recall by >= 20 points at equal or better precision, Vehicle @ IoU 0.7,
   Pedestrian / Cyclist @ 0.5 (3-D IoU); neither recovery nor backward completion lowers precision
   by more than 2 points.
2. The real KITTI tracking sample with ground truth turned into noisy detections: same direction.
3. Tracker + refinement (given detections and flow) >= 100 frames/s on one core.

Detections are ground truth degraded by :func:`fast3d.pseudo_labeling.synthetic.noisy_detections`
(misses, per-object confidence levels, jitter, a source-domain size bias, flips, false positives)
unless ``--model RUN`` gives a trained built-in detector. Flow: the simulator's ground truth
and/or the ICP estimator (``--flow gt icp``).

Usage::

    .venv/bin/python benchmarks/bench_pseudo_labels.py --sequences 4 --frames 100 --flow gt icp \
        --icp-sequences 2 --kitti --cache /tmp/fast3d_bench_pl
    # the source model's three-scale TTA detections instead of degraded ground truth (cached):
    .venv/bin/python benchmarks/bench_pseudo_labels.py --model /tmp/s2/runs/full16-SO-center \
        --flow gt icp --cache /tmp/fast3d_bench_pl
    # one refinement setting changed, e.g. the paper's recovery tails:
    ... --refine recovery_tail=keep
"""

from __future__ import annotations

import argparse
import os
import pickle
import platform
import time
from pathlib import Path

import numpy as np

from fast3d.pseudo_labeling import (PseudoLabelConfig, QualityConfig, generate_pseudo_labels,
                                    quality)
from fast3d.pseudo_labeling.pipeline import generate_tracks
from fast3d.pseudo_labeling.synthetic import NoiseConfig, noisy_detections
from fast3d.records import CLASS_NAMES

STAGES = ("thresholded", "tracked", "filtered", "corrected", "recovered", "completed")
NOISE = NoiseConfig(size_scale=0.92)  # source (KITTI-like) models predict smaller objects


def _cached(cache: Path | None, name: str, make):
    if cache is None:
        return make()
    path = cache / f"{name}.pkl"
    if path.exists():
        with open(path, "rb") as fh:
            return pickle.load(fh)
    obj = make()
    cache.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        pickle.dump(obj, fh, protocol=4)
    return obj


def simulated(preset: str, n: int, frames: int, seed: int, cache: Path | None):
    from fast3d.simulator import simulate_sequence

    def make(i):
        pairs = list(simulate_sequence(preset, frames, seed, index=i))
        return [p[0] for p in pairs], [p[1] for p in pairs]
    return [_cached(cache, f"sim_{preset}_{frames}_{seed}_{i}", lambda i=i: make(i)) for i in range(n)]


def icp_flows(frames, name: str, cache: Path | None):
    from fast3d.flow.interface import make_estimator

    def make():
        est = make_estimator("icp")
        return [est.estimate(frames[i], frames[i + 1]) for i in range(len(frames) - 1)] + [None]
    return _cached(cache, f"icp_{name}", make)


def model_detections(run_dir: str, frames, name: str, cache: Path | None,
                     horizontal_classes: tuple[str, ...] = ()):
    """Three-scale TTA detections of a trained built-in detector (Sec. 3.1; scores calibrated by
    the run's ``calibration.json``), all scores kept: ``TTAConfig()`` with ``score_threshold=0``
    (``horizontal_classes``: those classes scaled in x and y only, not in the paper).
    The pipeline thresholds at 0.8 itself, and greedy NMS processes every box >= 0.8 before any
    lower one, so the >= 0.8 set equals that of ``TTAConfig()``'s own 0.8 threshold."""
    from fast3d.detection import TTAConfig, detect_tta, load_detector

    def make():
        import torch
        torch.set_num_threads(1)
        det = load_detector(run_dir, device="cpu")
        return detect_tta(det, frames, TTAConfig(score_threshold=0.0,
                                                 horizontal_classes=horizontal_classes))
    xy = "".join(f"_xy{c.lower()}" for c in sorted(horizontal_classes))
    return _cached(cache, f"dets_{Path(run_dir).name}{xy}_{name}", make)


#: the refinement rules before 2026-12-12 (the paper's recovery and backward completion tests,
#: without the motion check, re-anchoring, tail cut and duplicate drops added for precision;
#: the inside-area drops of 2026-12-17 were on in the "(before)" rows of that day's runs)
BEFORE = dict(backward_motion_check=False, recovery_tail="keep", recovery_anchor="tracker",
              recovery_duplicate_iou=None, recovery_duplicate_inside=None)
BEFORE_STAGES = ("recovered (before)", "completed (before)")


def _fields(changes: list[str]) -> dict:
    import ast
    kw = {}
    for item in changes:
        key, _, val = item.partition("=")
        try:
            kw[key] = ast.literal_eval(val)
        except (ValueError, SyntaxError):
            kw[key] = val
    return kw


def refinement_config(changes: list[str], tracker: list[str] = ()) -> PseudoLabelConfig:
    """``PseudoLabelConfig()`` with ``FIELD=VALUE`` changes of its refinement and of its tracker
    (values parsed as Python literals, else kept as strings)."""
    from dataclasses import replace
    cfg = PseudoLabelConfig()
    return replace(cfg, refinement=replace(cfg.refinement, **_fields(changes)),
                   tracker=replace(cfg.tracker, **_fields(list(tracker))))


def _before(frames, flows, dets, cfg):
    from dataclasses import replace
    cfg = replace(cfg, refinement=replace(cfg.refinement, **BEFORE))
    out = generate_pseudo_labels(frames, dets, flows, cfg)
    return {BEFORE_STAGES[0]: out["recovered"], BEFORE_STAGES[1]: out["completed"]}


def evaluate(seqs, dets_per_seq, cfg=PseudoLabelConfig(), baseline: bool = False,
             before: bool = False) -> tuple[dict, float, int]:
    """Quality of every stage over all sequences, plus pipeline seconds and frames. With
    ``baseline``, also the AB3DMOT-style Kalman tracker (hand-crafted constant-velocity motion,
    :mod:`fast3d.baselines`) on the same thresholded detections, alone and followed by the same
    refinement (its recovery and backward completion still use flow). With ``before``, also the
    recovered / completed stages under the :data:`BEFORE` rules."""
    names = STAGES + (BASELINE_STAGES if baseline else ()) + (BEFORE_STAGES if before else ())
    per_stage = {s: [] for s in names}
    gts, secs, nfr = [], 0.0, 0
    for (frames, flows), dets in zip(seqs, dets_per_seq):
        generate_tracks(frames[:3], dets[:3], flows[:3], cfg)  # warm (numba caches)
        t = time.perf_counter()
        out = generate_pseudo_labels(frames, dets, flows, cfg)
        secs += time.perf_counter() - t
        nfr += len(frames)
        if baseline:
            out.update(_kalman(frames, flows, out["thresholded"], cfg))
        if before:
            out.update(_before(frames, flows, dets, cfg))
        for s in names:
            per_stage[s] += out[s]
        gts += [f.boxes for f in frames]
    q = {s: quality(per_stage[s], gts) for s in names}
    q["loose"] = {s: quality(per_stage[s], gts, LOOSE)
                  for s in STAGES + (BEFORE_STAGES if before else ())}
    return q, secs, nfr


#: the paper's second IoU set (Sec. 4.1): 0.5 vehicles, 0.25 pedestrians / cyclists
LOOSE = QualityConfig(iou_thresholds=(("Vehicle", 0.5), ("Pedestrian", 0.25), ("Cyclist", 0.25)))


BASELINE_STAGES = ("kalman tracked", "kalman + refinement")


def _kalman(frames, flows, thresholded, cfg):
    from fast3d.baselines import track_kalman
    from fast3d.pseudo_labeling.pipeline import stages_to_sensor, to_world
    from fast3d.refinement import refine, frame_times
    _, ref_cfg = cfg.resolved()
    times = frame_times(frames, 0.1)
    kal = track_kalman(to_world(frames, thresholded), times).to_trackset(frames, flows)
    st = refine(kal, frames, flows, ref_cfg)
    sensor = stages_to_sensor(frames, {"t": st["tracked"], "c": st["completed"]})
    return {BASELINE_STAGES[0]: sensor["t"], BASELINE_STAGES[1]: sensor["c"]}


def speed(seqs, dets_per_seq, cfg=PseudoLabelConfig()) -> tuple[float, float]:
    """Frames per second of thresholding + tracking + all refinement stages, pinned to one core:
    ``(wall-clock, CPU-time)``; best of 3 runs per sequence. On a shared machine the CPU-time
    figure is the one-core throughput, the wall-clock one includes waiting for the core."""
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):  # pragma: no cover
        pass
    wall, cpu, frames = 0.0, 0.0, 0
    for (fr, fl), dets in zip(seqs, dets_per_seq):
        generate_tracks(fr[:3], dets[:3], fl[:3], cfg)
        bw, bc = np.inf, np.inf
        for _ in range(3):
            t, c = time.perf_counter(), time.process_time()
            generate_tracks(fr, dets, fl, cfg)
            bw, bc = min(bw, time.perf_counter() - t), min(bc, time.process_time() - c)
        wall, cpu, frames = wall + bw, cpu + bc, frames + len(fr)
    return frames / wall, frames / cpu


def table(q: dict, title: str) -> str:
    names = [s for s in STAGES + BASELINE_STAGES + BEFORE_STAGES if s in q]
    lines = [f"### {title}", "", "| stage | " + " | ".join(f"{c} P / R / AP" for c in CLASS_NAMES) + " |",
             "|---|" + "---|" * len(CLASS_NAMES)]
    for s in names:
        cells = []
        for c in CLASS_NAMES:
            a = q[s][c]["all"]
            f = lambda v: "-" if v != v else f"{100 * v:.1f}"  # noqa: E731
            cells.append(f"{f(a['precision'])} / {f(a['recall'])} / {f(a['ap'])}")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    n_gt = {c: q["thresholded"][c]["all"]["num_gt"] for c in CLASS_NAMES}
    lines += ["", f"ground-truth boxes scored: {n_gt}"]
    return "\n".join(lines)


def goals(q: dict) -> str:
    out = []
    for c in CLASS_NAMES:
        t, f = q["thresholded"][c]["all"], q["completed"][c]["all"]
        if t["num_gt"] == 0:
            continue
        pct = lambda v: 100 * v if v == v else float("nan")  # noqa: E731
        dr = pct(f["recall"]) - pct(t["recall"])
        dp = pct(f["precision"]) - pct(t["precision"])
        ok = dr >= 20 and dp >= 0
        drops = []
        rules = [("", ("recovered", "completed"))]
        if BEFORE_STAGES[0] in q:
            rules.append((" (before)", BEFORE_STAGES))
        for name, qq in (("strict", q), ("loose", q["loose"])):
            for tag, (rs, cs) in rules:
                p = {s: pct(qq[s][c]["all"]["precision"]) for s in ("corrected", rs, cs)}
                drops.append(f"{name} IoU{tag}: recovery {p[rs] - p['corrected']:+.1f}, backward "
                             f"{p[cs] - p[rs]:+.1f}")
        out.append(f"- {c}: recall {pct(t['recall']):.1f} -> {pct(f['recall']):.1f} ({dr:+.1f} pts), "
                   f"precision {pct(t['precision']):.1f} -> {pct(f['precision']):.1f} ({dp:+.1f}): "
                   f"goal {'MET' if ok else 'MISSED'}. Precision change ({'; '.join(drops)}; "
                   "limit -2.0)")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="waymo-like")
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--noise-seeds", type=int, default=1, help="detection noise draws per sequence")
    ap.add_argument("--flow", nargs="+", default=["gt"], choices=("gt", "icp"))
    ap.add_argument("--icp-sequences", type=int, default=None,
                    help="sequences scored with ICP flow (default: all of --sequences, so that "
                         "both flows score the same sequences; ICP takes ~1 min per 100 frames)")
    ap.add_argument("--kitti", action="store_true", help="also the real KITTI tracking sample")
    ap.add_argument("--model", help="training run folder of a built-in source detector (its "
                    "detections replace the noisy ground truth)")
    ap.add_argument("--tta-horizontal-classes", nargs="+", default=[], metavar="CLASS",
                    help="with --model: these classes' TTA boxes from the cloud scaled in x and "
                         "y only (fast3d.detection.TTAConfig.horizontal_classes)")
    ap.add_argument("--baseline", action="store_true",
                    help="also the AB3DMOT-style Kalman tracker (fast3d.baselines)")
    ap.add_argument("--before", action="store_true",
                    help="also the recovered / completed stages under the rules before 2026-12-12")
    ap.add_argument("--cache", type=Path, default=None, help="cache simulated data and ICP flow")
    ap.add_argument("--refine", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="RefinementConfig fields to change, e.g. size_rank=common_box")
    ap.add_argument("--tracker", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="TrackerConfig fields to change, e.g. walking_cyclists=False")
    args = ap.parse_args()
    if args.tta_horizontal_classes and not args.model:
        ap.error("--tta-horizontal-classes needs --model")
    cfg = refinement_config(args.refine, args.tracker)
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")
    seqs = simulated(args.preset, args.sequences, args.frames, args.seed, args.cache)
    reports = []
    for flow in args.flow:
        use = seqs if flow == "gt" else seqs[:args.icp_sequences]  # None: all
        if flow == "icp":
            use = [(fr, icp_flows(fr, f"{args.preset}_{args.frames}_{args.seed}_{i}", args.cache))
                   for i, (fr, _) in enumerate(use)]
        for ns in range(1 if args.model else args.noise_seeds):
            key = f"{args.preset}_{args.frames}_{args.seed}"
            dets = ([model_detections(args.model, fr, f"{key}_{i}", args.cache,
                                      tuple(args.tta_horizontal_classes))
                     for i, (fr, _) in enumerate(use)] if args.model
                    else [noisy_detections([f.boxes for f in fr], NOISE, seed=100 * ns + i)
                          for i, (fr, _) in enumerate(use)])
            q, secs, nfr = evaluate(use, dets, cfg, baseline=args.baseline, before=args.before)
            src = f"detector {args.model}" if args.model else f"noise seed {ns}"
            if args.model and args.tta_horizontal_classes:
                src += f" (x-y TTA for {', '.join(args.tta_horizontal_classes)})"
            title = (f"{args.preset}: {len(use)} sequences x {args.frames} frames, {flow} flow, "
                     f"{src} (P / R / AP %, 3-D IoU 0.7 / 0.5 / 0.5, 0-75 m, +-60 deg)")
            loose = {**q["loose"], "thresholded": q["loose"]["thresholded"]}
            reports.append(table(q, title) + "\n\n" + table(loose, title.replace(
                "0.7 / 0.5 / 0.5", "0.5 / 0.25 / 0.25 (loose)")) + "\n\n" + goals(q))
            print(reports[-1], "\n", flush=True)
            if ns == 0:
                fps, fps_cpu = speed(use, dets, cfg)
                print(f"speed ({flow} flow): tracker + refinement on one core: {fps_cpu:.0f} "
                      f"frames/s of CPU time, {fps:.0f} frames/s wall clock (goal >= 100); "
                      f"whole pipeline incl. per-stage export {nfr / secs:.0f} frames/s wall "
                      f"clock; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores\n",
                      flush=True)
    if args.kitti:
        kitti(args, NOISE)
    print(f"total: {time.perf_counter() - t_wall:.0f} s wall clock, {time.process_time() - t_cpu:.0f} s "
          f"CPU; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)


def kitti(args, noise: NoiseConfig) -> None:
    from fast3d.data import open_dataset
    root = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "kitti_tracking_mini"
    if not root.exists():
        print(f"KITTI sample not found at {root}: skipped")
        return
    ds = open_dataset(root, format="kitti-tracking")
    seq = ds.sequence(ds.sequence_ids()[0])
    frames = [seq.frame(i) for i in range(len(seq))]
    flows = icp_flows(frames, "kitti_0000", args.cache)
    dets = [noisy_detections([f.boxes for f in frames], noise, seed=s) for s in range(10)]
    q, _, _ = evaluate([(frames, flows)] * 10, dets, refinement_config(args.refine, args.tracker),
                       before=args.before)
    print(table(q, f"KITTI tracking 0000 (real, {len(frames)} frames), ICP flow, GT -> noisy "
                   "detections, 10 noise draws pooled"))
    print(goals(q))


if __name__ == "__main__":
    main()
