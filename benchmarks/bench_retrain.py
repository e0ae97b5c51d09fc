"""What limits a self-training cycle: the labels or the re-training schedule? (issue 9)

Re-trains cycle 1 of a finished ``fast3d run`` folder outside the run, from the run's source
model (``<head>/so/train/model``) with the run's re-training recipe (the source model's config,
:func:`fast3d.self_training.steps.retrain_config`, the run's size-prior setting) on the run's target
training frames, once per ``--labels`` entry:

- ``gt``: the target ground truth, restricted to what pseudo-labels can hold (boxes with points,
  +-60 deg, < 75 m): the ceiling of the schedule, what perfect pseudo-labels would give;
- a method folder name (``fast3d``, ``kalman_tracker``, ``naive_st``): that method's own cycle-1
  pseudo-labels (the stage the run trained on, from its ``labels/done.json``, unless ``--stage``);
- ``METHOD_tp``: those labels without the ones on no object (one-to-one per class by BEV IoU
  above ``MATCH_IOU``, the loose pedestrian threshold), i.e. the method's boxes at 100 % precision;
- ``gt_of_METHOD``: the ground-truth boxes of exactly the objects ``METHOD_tp`` holds, i.e. the
  method's recall with perfect boxes. ``METHOD`` -> ``METHOD_tp`` -> ``gt_of_METHOD`` -> ``gt``
  splits the gap to the ceiling into false positives, box errors and missed objects;
- ``METHOD_gt-COMPONENT-CLASS`` (e.g. ``fast3d_gt-w-Pedestrian``, ``fast3d_gt-xy-Vehicle``): the
  method's labels with one box component of its ``CLASS`` labels on an object copied from that
  object's ground truth (``bench_box_errors.ORACLES``: xy, z, l, w, h, lwh, z+h, yaw, or
  ``box``: all seven), the others as they are: what that component's errors cost the re-trained
  model (``box``: what one class's box errors cost, the other classes as labelled);

at each ``--lr`` (AdamW peak learning rate of the one-cycle schedule; the paper's 3e-4) and
``--epochs`` (with ``--refit-anchors``, the anchor head's anchor sizes refitted to the labels'
class means), with the run's cycle-1 seed (its ``seed`` + 1, or ``--seed``) and its
``refit_size_prior``, then scores every model on the held-out target sets ``--heldout`` with
``bench_heldout.py``'s protocol (no TTA, Waymo AP LEVEL_1, +-45 deg, 0-75 m). A model already
trained into ``--out`` is reused only when its saved config has the same learning rate, epochs
and seed and it was fine-tuned from this run's source model (else the script stops). ``--json``
writes every figure. ``--cycle N`` trains on a method's cycle-``N`` pseudo-labels instead, still
from the source model (the run trains cycle ``N`` from cycle ``N - 1``'s model): whether a later
cycle's labels or the model they continue is the limit.

Target labels are used here to *measure* (the ``gt`` rows); the pipeline never reads them.

Usage::

    .venv/bin/python benchmarks/bench_retrain.py --run /tmp/s14/t14 --out /tmp/s14/retrain \
        --labels gt fast3d kalman_tracker --lr 3e-4 1e-3 \
        --heldout /tmp/s9/heldout704 /tmp/s10/heldout705 --threads 2
    # where the gap to the ceiling comes from (false positives, box errors, missed objects):
    ... --labels gt fast3d fast3d_tp gt_of_fast3d --lr 1e-3
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import yaml

from bench_box_errors import ORACLES as BOX_ORACLES

#: the components a label set can take from the ground truth: bench_box_errors' and the whole box
ORACLES = {**BOX_ORACLES, "box": list(range(7))}
from bench_heldout import CELLS, cell_name, count_gt, load_gt, score
from fast3d.data import open_dataset
from fast3d.data.boxes_io import read_sequence_boxes
from fast3d.detection.voxelize import in_fov
from fast3d.records import CLASS_NAMES
from fast3d.self_training import steps as S
from fast3d.tracking.config import TrackerConfig
from fast3d.tracking.tracker import associate

#: BEV IoU above which a pseudo-label counts as found on a ground-truth object (``_tp`` / ``gt_of_``)
MATCH_IOU = 0.25


def in_view(boxes: np.ndarray, fov_deg: float = 60.0, max_range: float = 75.0) -> np.ndarray:
    """Which boxes lie in the labelling view (+-``fov_deg``, closer than ``max_range`` m)."""
    return in_fov(boxes[:, :2], fov_deg) & (np.linalg.norm(boxes[:, :2], axis=1) < max_range)


def gt_labels(frames_of_seq, fov_deg: float = 60.0, max_range: float = 75.0):
    """Ground truth a pseudo-label could hold: boxes with points, in the labelling view."""
    return [f.boxes.select((f.boxes.num_points > 0) & in_view(f.boxes.boxes, fov_deg, max_range))
            for f in frames_of_seq]


def match_labels(labels, gt, min_iou: float = MATCH_IOU) -> tuple[np.ndarray, np.ndarray]:
    """``(label_index, gt_index)``: one-to-one pairs of the same class with BEV IoU above
    ``min_iou`` (the tracker's Hungarian association, :func:`fast3d.tracking.tracker.associate`)."""
    return associate(labels.boxes, labels.classes, gt,
                     TrackerConfig(association_iou="bev", class_aware=True, min_iou=min_iou))


def split_labels(labels: str) -> tuple[str, str]:
    """``(kind, method)``: ``("gt", "")``, ``("own", m)``, ``("tp", m)``, ``("gt_of", m)`` or
    ``("gt-COMPONENT-CLASS", m)``."""
    if labels == "gt":
        return "gt", ""
    if labels.startswith("gt_of_"):
        return "gt_of", labels[len("gt_of_"):]
    if labels.endswith("_tp"):
        return "tp", labels[:-len("_tp")]
    if "_gt-" in labels:
        method, oracle = labels.split("_gt-", 1)
        component, _, cls = oracle.partition("-")
        if component not in ORACLES or cls not in CLASS_NAMES:
            raise SystemExit(f"--labels {labels}: expected METHOD_gt-COMPONENT-CLASS with a "
                             f"component of {list(ORACLES)} and a class name")
        return f"gt-{oracle}", method
    return "own", labels


def with_oracle(lab, gt, li, gi, kind: str):
    """``lab`` with the ``gt-COMPONENT-CLASS`` component of its matched ``CLASS`` boxes from ``gt``."""
    component, _, cls = kind[len("gt-"):].partition("-")
    sel = lab.classes[li] == cls
    boxes = lab.boxes.copy()
    cols = ORACLES[component]
    boxes[np.ix_(li[sel], cols)] = gt.boxes[np.ix_(gi[sel], cols)]
    return lab.with_(boxes=boxes)


def label_stage(run: Path, head: str, labels: str, stage: str | None, cycle: int = 1) -> str | None:
    """The pseudo-label stage to train on: ``stage``, else the one the run trained on."""
    kind, method = split_labels(labels)
    if kind == "gt" or stage:
        return stage
    marker = run / head / method / f"cycle{cycle}" / "labels" / "done.json"
    if not marker.is_file():
        raise SystemExit(f"{marker}: no finished cycle-{cycle} pseudo-labels of {method!r} in this run")
    return json.loads(marker.read_text())["result"]["final_stage"]


def reusable(out: Path, lr: float, epochs: int, seed: int, so_digest: str) -> bool:
    """Whether ``out`` holds a finished model of these settings, fine-tuned from the run's SO."""
    from fast3d.detection.checkpoint import load_checkpoint, read_run_config
    if not (out / "checkpoint.pt").is_file() or not (out / "train_log.json").is_file():
        return False
    if len(json.loads((out / "train_log.json").read_text())["history"]) < epochs:
        return False  # unfinished: training resumes it
    cfg = read_run_config(out)
    init = load_checkpoint(out).get("init_digest")
    if (cfg.lr, cfg.epochs, cfg.seed) != (lr, epochs, seed) or init != so_digest:
        raise SystemExit(f"{out}: holds a model of other settings (lr {cfg.lr}, {cfg.epochs} "
                         f"epochs, seed {cfg.seed}, or another initial model); use another --out")
    return True


def training_samples(run: Path, head: str, labels: str, stage: str | None, cycle: int = 1) -> list:
    ds = open_dataset(run / "data" / "target_train" / "dataset")
    data = []
    kind, method = split_labels(labels)
    for sid in ds.sequence_ids():
        seq = ds.sequence(sid)
        frames = [seq.frame(i) for i in range(len(seq))]
        if kind == "gt":
            lab = gt_labels(frames)
        else:
            path = run / head / method / f"cycle{cycle}" / "labels" / stage / f"{sid}.npz"
            if not path.is_file():
                raise SystemExit(f"{path}: no cycle-{cycle} pseudo-labels of {method!r} in this run")
            lab = read_sequence_boxes(path)[1]
            if len(lab) != len(frames):
                raise SystemExit(f"{path}: {len(lab)} label frames for {len(frames)} frames")
            if kind != "own":
                gt = gt_labels(frames)
                pairs = [match_labels(b, g) for b, g in zip(lab, gt)]
                lab = [b.select(li) if kind == "tp" else g.select(gi) if kind == "gt_of"
                       else with_oracle(b, g, li, gi, kind)
                       for b, g, (li, gi) in zip(lab, gt, pairs)]
        data += list(zip(frames, lab))
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="a finished fast3d run folder")
    ap.add_argument("--out", type=Path, required=True, help="folder for the re-trained models")
    ap.add_argument("--head", default="center")
    ap.add_argument("--labels", nargs="+", default=["gt", "fast3d"])
    ap.add_argument("--stage", default=None, help="pseudo-label stage (default: the run's)")
    ap.add_argument("--lr", type=float, nargs="+", default=[3e-4])
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--heldout", type=Path, nargs="+", required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--refit-anchors", action="store_true",
                    help="anchor head: re-train with its anchor sizes refitted to the labels' "
                         "class means (steps.retrain_config(refit_anchors=True); models named "
                         "...-anchors)")
    ap.add_argument("--seed", type=int, default=None,
                    help="training seed (default: the run's cycle-1 seed, its seed + 1; another "
                         "one measures the training's own spread; models named ...-s<seed>)")
    ap.add_argument("--cycle", type=int, default=1,
                    help="train on this cycle's pseudo-labels of the method (default 1), still "
                         "from the source model: whether a later cycle's labels are worth more "
                         "from the source model than from the previous cycle's, as the run "
                         "trains them (models named ...-c<cycle>)")
    args = ap.parse_args()
    if args.cycle < 1:
        raise SystemExit(f"--cycle {args.cycle}: expected a cycle number >= 1")
    if args.refit_anchors and args.head != "anchor":
        raise SystemExit(f"--refit-anchors is for the anchor head; --head is {args.head!r}")
    torch.set_num_threads(args.threads)
    from fast3d.detection.checkpoint import load_checkpoint
    from fast3d.detection.train import weights_digest
    so = args.run / args.head / "so" / "train" / "model"
    fs = args.run / args.head / "fs" / "train" / "model"
    run_cfg = yaml.safe_load((args.run / "config.yaml").read_text())
    seed = int(run_cfg.get("seed", 0)) + 1 if args.seed is None else args.seed
    refit = bool(run_cfg.get("self_training", {}).get("refit_size_prior", True))
    so_digest = weights_digest(load_checkpoint(so)["model"])
    models = {"SO": so, **({"FS": fs} if (fs / "checkpoint.pt").is_file() else {})}
    for labels in args.labels:
        data = None
        stage = label_stage(args.run, args.head, labels, args.stage, args.cycle)
        for lr in args.lr:
            name = (f"{labels}-lr{lr:g}-e{args.epochs}" + ("-anchors" if args.refit_anchors else "")
                    + (f"-s{seed}" if args.seed is not None else "")
                    + (f"-c{args.cycle}" if args.cycle != 1 else ""))
            out = args.out / name
            if not reusable(out, lr, args.epochs, seed, so_digest):
                data = data or training_samples(args.run, args.head, labels, stage, args.cycle)
                print(f"training {name}: {len(data)} frames, {sum(len(b) for _, b in data)} boxes",
                      flush=True)
                cfg = S.retrain_config(so, args.epochs, lr, seed, refit_size_prior=refit,
                                       refit_anchors=args.refit_anchors)
                S.train(iter(data), cfg, out, "cpu", init_from=so, progress=False)
            models[name] = out
    names = [cell_name(*c) for c in CELLS]
    report = {"run": str(args.run), "epochs": args.epochs, "sets": {}}
    for data_dir in args.heldout:
        frames, gt = load_gt(data_dir)
        counts = count_gt(gt)
        rows = {name: score(m, frames, gt, counts) for name, m in models.items()}
        report["sets"][str(data_dir)] = rows
        print(f"\n### {data_dir.name}\n")
        print("| model | " + " | ".join(names) + " |")
        print("|---|" + "---|" * len(names))
        for name, r in rows.items():
            print(f"| {name} | " + " | ".join("-" if r[n] is None else f"{r[n]:.1f}" for n in names)
                  + " |", flush=True)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
