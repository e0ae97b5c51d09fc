"""Benchmark of the scene-flow stage (issue 7 goals) on simulated Waymo-like sequences and the
real Argoverse 2 pair in ``../shared/data``.

Goals measured:
1. Waymo-like simulated pairs: foreground-dynamic EPE <= 0.08 m, foreground-static and
   background EPE <= 0.03 m, per-box mean-flow error < 0.10 m for >= 90 % of moving boxes with
   >= 15 points. Evaluated on non-ground points within +-51.2 m of the sensor (the ZeroFlow /
   ICP-Flow protocol); full-range figures are printed too.
2. Real AV2 pair: three-way EPE <= 0.10 m (non-ground points within +-50 m, AV2 protocol).
3. <= 1 s per frame pair of ~150,000 points end to end (both frames' ground removal included,
   nothing cached), 2 cores. Wall time and process CPU time are both reported, with the load.

4. (``--processes 1 2``, instead of 1-3) throughput of the flow of whole sequences
   (:func:`fast3d.flow.interface.write_flows`, the ``fast3d run`` flow stage) in that many
   worker processes: ``--sequences`` x ``--frames`` simulated frames written to a flow folder
   with each count, the files checked to be the same bytes.

Usage: ``.venv/bin/python benchmarks/bench_flow.py [--sequences 6] [--frames 3] [--workers 1]
[--timing-workers 1 2]``; ``.venv/bin/python benchmarks/bench_flow.py --sequences 4 --frames 20
--processes 1 2`` (the ``quick`` run's target training split)
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from fast3d.evaluation.flow_metrics import box_mean_flow_errors, scene_flow_metrics, three_way_epe
from fast3d.flow import ESTIMATORS, ICPFlowConfig, make_estimator
from fast3d.simulator import simulate_sequence

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def _within(points: np.ndarray, half: float) -> np.ndarray:
    return (np.abs(points[:, 0]) <= half) & (np.abs(points[:, 1]) <= half)


def score(pred, gt, frame, half: float | None):
    """Metrics of one pair on non-ground points (within ``+-half`` m if given)."""
    m = ~gt.is_ground if gt.is_ground is not None else np.ones(len(gt), bool)
    if half is not None:
        m &= _within(frame.xyz, half)
    fg = gt.instance_ids >= 0
    return (three_way_epe(pred, gt, fg, mask=m), scene_flow_metrics(pred, gt, mask=m),
            box_mean_flow_errors(pred, gt, mask=m))


def summarise(rows):
    """Point-weighted EPE per category over pairs, plus box statistics."""
    out = {}
    for c in ("fd", "fs", "bs"):
        n = np.array([r[0]["n_" + c] for r in rows], float)
        v = np.array([r[0][c] if r[0]["n_" + c] else 0.0 for r in rows])
        out[c] = float((v * n).sum() / max(n.sum(), 1))
    out["three_way"] = float(np.mean([out["fd"], out["fs"], out["bs"]]))
    n = np.array([r[1]["num_points"] for r in rows], float)
    for k in ("epe3d", "acc_strict", "acc_relaxed", "outliers"):
        out[k] = float(np.nansum([r[1][k] * w for r, w in zip(rows, n)]) / max(n.sum(), 1))
    err = np.concatenate([r[2].error for r in rows])
    sel = np.concatenate([r[2].moving & (r[2].num_points >= 15) for r in rows])
    out["boxes"] = int(sel.sum())
    out["box_ok"] = float(np.mean(err[sel] < 0.10)) if sel.any() else float("nan")
    out["box_median"] = float(np.median(err[sel])) if sel.any() else float("nan")
    return out


def variants(args):
    """``(label, estimator name, config)`` rows: one ``icp`` row per ablation value, then the
    baselines (all on the same pairs)."""
    rows = [(f"icp[{v}]" if args.spatial_targets else "icp", "icp",
             ICPFlowConfig(spatial_targets=v) if v else None)
            for v in (args.spatial_targets or [None])]
    return rows + [(n, n, None) for n in ESTIMATORS if n != "icp"]


def simulated(args):
    pairs = []
    for s in range(args.sequences):
        data = list(simulate_sequence(args.preset, args.frames, seed=args.seed + s))
        pairs += [(data[i][0], data[i + 1][0], data[i][1]) for i in range(len(data) - 1)]
    res = {}
    for label, name, cfg in variants(args):
        rows_box, rows_all, wall, cpu = [], [], [], []
        for ft, fn, gt in pairs:
            est = make_estimator(name, cfg, workers=args.workers)   # fresh: nothing cached
            t0, c0 = time.perf_counter(), time.process_time()
            pred = est.estimate(ft, fn)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            rows_box.append(score(pred, gt, ft, 51.2))
            rows_all.append(score(pred, gt, ft, None))
        res[label] = (summarise(rows_box), summarise(rows_all), float(np.mean(wall)),
                     float(np.mean(cpu)))
    return res, pairs


def av2_frames():
    """The two sweeps and ground-truth flow of the AV2 sample, or ``None``."""
    try:
        from fast3d.data.av2 import open_av2
    except ImportError:
        return None
    root = SHARED / "av2_sensor_mini"
    if not root.is_dir():
        return None
    ds = open_av2(root)
    seq = ds.sequence(ds.sequence_ids()[0])
    return seq.frame(0), seq.frame(1), seq.flow(0)


def av2(args):
    got = av2_frames()
    if got is None:
        return None
    f0, f1, gt = got
    out = {}
    for label, name, cfg in variants(args):
        est = make_estimator(name, cfg, workers=args.workers)
        t0, c0 = time.perf_counter(), time.process_time()
        pred = est.estimate(f0, f1)
        out[label] = (summarise([score(pred, gt, f0, 50.0)]), time.perf_counter() - t0,
                     time.process_time() - c0, len(f0))
    return out


def timing(frames, repeats: int, workers: int):
    """Best-of-``repeats`` wall and CPU seconds of the default estimator on one pair, nothing
    cached, split into preparation (world transform + ground removal of both frames) and the
    rest."""
    from fast3d.flow.estimators import frame_rng
    from fast3d.flow.icp_flow import rigid_flow
    from fast3d.flow.prepare import prepare_frame

    ft, fn = frames
    cfg = ICPFlowConfig()
    best = {"wall": np.inf, "cpu": np.inf, "prep_cpu": np.inf}
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        pt = prepare_frame(ft, cfg.ground, frame_rng(ft, cfg.seed))
        pn = prepare_frame(fn, cfg.ground, frame_rng(fn, cfg.seed))
        c1 = time.process_time()
        rigid_flow(pt, pn, fn.timestamp - ft.timestamp, cfg, frame_rng(ft, cfg.seed + 1), workers)
        best["wall"] = min(best["wall"], time.perf_counter() - t0)
        best["cpu"] = min(best["cpu"], time.process_time() - c0)
        best["prep_cpu"] = min(best["prep_cpu"], c1 - c0)
    return best


def throughput(args) -> None:
    """Frames per second of the flow of whole sequences with each of ``args.processes``."""
    import tempfile

    from fast3d.data import open_dataset
    from fast3d.flow import open_flow_folder
    from fast3d.flow.interface import write_flows
    from fast3d.simulator import simulate_dataset
    with tempfile.TemporaryDirectory() as tmp:
        ds = open_dataset(simulate_dataset(args.preset, Path(tmp) / "data", args.sequences,
                                           args.frames, args.seed, workers=os.cpu_count() or 1))
        seqs = [ds.sequence(s) for s in ds.sequence_ids()]
        jobs = [(q, "forward", list(range(len(q) - 1))) for q in seqs]
        pairs = sum(len(j[2]) for j in jobs)
        print(f"### Flow of {len(seqs)} {args.preset} sequences x {args.frames} frames "
              f"({pairs} pairs), default icp, workers={args.workers}\n")
        print("| processes | wall s | pairs / s | load before |")
        print("|---|---|---|---|")
        files = {}
        for n in args.processes:
            out = Path(tmp) / f"flow{n}"
            load = os.getloadavg()[0]
            t = time.perf_counter()
            write_flows(open_flow_folder(out), jobs, make_estimator("icp", workers=args.workers), n)
            wall = time.perf_counter() - t
            files[n] = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*.npz"))}
            print(f"| {n} | {wall:.1f} | {pairs / wall:.2f} | {load:.1f} |")
        same = all(f == files[args.processes[0]] for f in files.values())
        print(f"\nflow files the same bytes for every process count: {same}")
        if not same:
            raise SystemExit("the flow files differ between process counts")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="waymo-like")
    ap.add_argument("--sequences", type=int, default=6)
    ap.add_argument("--frames", type=int, default=3, help="frames per sequence (pairs = frames-1)")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--workers", type=int, default=1, help="KD-tree query threads")
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the timing runs")
    ap.add_argument("--spatial-targets", nargs="+", choices=["lone", "all", "none"],
                    help="ablation: one icp row per ICPFlowConfig.spatial_targets value")
    ap.add_argument("--timing-workers", type=int, nargs="+", default=[1],
                    help="KD-tree query threads of the timing runs (one line each)")
    ap.add_argument("--processes", type=int, nargs="+",
                    help="time the flow of whole sequences with these worker-process counts "
                         "instead (goal 4)")
    args = ap.parse_args()
    if args.processes:
        return throughput(args)
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=Path(__file__).resolve().parents[1]).stdout.strip()
    except OSError:
        commit = "?"
    print(f"commit {commit or '?'}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    load0 = os.getloadavg()
    sim, pairs = simulated(args)
    real = av2(args)
    load1 = os.getloadavg()
    npts = np.mean([len(p[0]) for p in pairs])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {load0[0]:.1f} -> {load1[0]:.1f}; workers={args.workers}; "
          f"icp default spatial_targets={ICPFlowConfig().spatial_targets}")
    print(f"\n### Simulated {args.preset}: {len(pairs)} pairs ({args.sequences} sequences x "
          f"{args.frames - 1}), mean {npts:,.0f} points per frame\n")
    print("| estimator | region | FD EPE | FS EPE | BS EPE | 3-way | EPE3D | AccS | AccR | Outl |"
          " moving boxes | box err < 0.10 | median box err | wall s/pair | CPU s/pair |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, (box, full, wall, cpu) in sim.items():
        for region, s in (("+-51.2 m", box), ("all", full)):
            print(f"| {name} | {region} | {s['fd']:.4f} | {s['fs']:.4f} | {s['bs']:.4f} | "
                  f"{s['three_way']:.4f} | {s['epe3d']:.4f} | {s['acc_strict']:.3f} | "
                  f"{s['acc_relaxed']:.3f} | {s['outliers']:.3f} | {s['boxes']} | "
                  f"{s['box_ok']:.3f} | {s['box_median']:.3f} | {wall:.3f} | {cpu:.3f} |")
    for w in args.timing_workers:
        t_sim = timing(pairs[0][:2], args.repeats, w)
        print(f"\nTiming (best of {args.repeats}, default icp, nothing cached, workers={w}), "
              f"simulated pair of {len(pairs[0][0]):,} + {len(pairs[0][1]):,} points: wall "
              f"{t_sim['wall']:.3f} s, CPU {t_sim['cpu']:.3f} s (of which preparation of both "
              f"frames {t_sim['prep_cpu']:.3f} s); load {os.getloadavg()[0]:.1f}")
    if real is None:
        print("\nAV2 pair: skipped (data or fast3d.data.av2 missing)")
        return
    n = next(iter(real.values()))[3]
    print(f"\n### Real Argoverse 2 pair ({n:,} points), non-ground within +-50 m\n")
    print("| estimator | FD EPE | FS EPE | BS EPE | 3-way EPE | moving boxes | box err < 0.10 |"
          " wall s | CPU s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, (s, wall, cpu, _) in real.items():
        print(f"| {name} | {s['fd']:.4f} | {s['fs']:.4f} | {s['bs']:.4f} | {s['three_way']:.4f} | "
              f"{s['boxes']} | {s['box_ok']:.3f} | {wall:.3f} | {cpu:.3f} |")
    for w in args.timing_workers:
        t_av2 = timing(av2_frames()[:2], args.repeats, w)
        print(f"\nTiming (best of {args.repeats}, default icp, workers={w}), AV2 pair: wall "
              f"{t_av2['wall']:.3f} s, CPU {t_av2['cpu']:.3f} s (preparation "
              f"{t_av2['prep_cpu']:.3f} s); load {os.getloadavg()[0]:.1f}")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
