"""Plain-text facts the run report states about itself: data, schedule, rules, machine."""

from __future__ import annotations

import os
import platform

from .config import RunConfig


def run_notes(cfg: RunConfig, seconds: float) -> list[str]:
    st = cfg.self_training
    sim = cfg.simulation
    notes = [f"Data: simulated {sim.source_preset} source ({sim.source_train_sequences} training "
             f"sequences) and {sim.target_preset} target ({sim.target_train_sequences} unlabelled "
             f"training, {sim.target_val_sequences} held-out validation sequences), "
             f"{sim.frames} frames each.",
             f"Self-training: {st.epochs_per_cycle} epochs per cycle at learning rate {st.lr} "
             f"(the detection package's AdamW with a one-cycle schedule peaking there), "
             + (f"at most {st.max_cycles} cycles; stop when consecutive cycles' pseudo-labels "
                f"agree at F1 >= {st.converged_agreement} (label-free rule; the paper only says "
                "'until convergence')." if st.max_cycles > 1 else
                "one cycle (max_cycles 1; the paper trains until convergence, 2-3 cycles)."),
             "Pseudo-label precision / recall use the target training ground truth, for this "
             "report only; the pipeline never reads target labels."]
    own = [f"{m.name}: {m.epochs_per_cycle}" for m in cfg.methods if m.epochs_per_cycle]
    if own:
        notes.append("Epochs per cycle set per method: " + ", ".join(own) + ".")
    capped = [f"{m.name}: {m.max_cycles}" for m in cfg.methods if m.max_cycles]
    if capped:
        notes.append("Most cycles set per method: " + ", ".join(capped) + ".")
    flat = [m.name for m in cfg.methods if m.tta and not m.tta_vertical]
    if flat:
        notes.append("TTA scales the points' x and y only, not their height (not in the paper): "
                     + ", ".join(flat) + ".")
    some = [f"{m.name} ({', '.join(m.tta_horizontal_classes)})" for m in cfg.methods
            if m.tta and m.tta_vertical and m.tta_horizontal_classes]
    if some:
        notes.append("TTA scales the points' x and y only for some classes, the others' "
                     "uniformly (not in the paper): " + ", ".join(some) + ".")
    tight = [m.name for m in cfg.methods if m.tta and m.tta_merge == "tightest"]
    if tight:
        notes.append("TTA merges each group of overlapping boxes into the smallest of those "
                     "above the pseudo-label threshold holding the most points, not the most "
                     "confident (not in the paper): "
                     + ", ".join(tight) + ".")
    refinements = {m.name: m.pseudo_label_config(cfg.pseudo_labeling).refinement
                   for m in cfg.methods if m.labels != "naive"}
    smooth = [f"{name} (+-{r.smooth_window:g} s)" for name, r in refinements.items()
              if r.smooth_window > 0]
    if smooth:
        notes.append("Each pseudo-label's centre is fitted to its track's detections within a "
                     "time window, not the tracker's state (not in the paper): "
                     + ", ".join(smooth) + ".")
    square = {name: tuple(r.square_classes) for name, r in refinements.items()}
    if any(square.values()):
        what = ("Some classes' pseudo-labels get a square footprint, length and width both their "
                "mean, as their heading is unreliable (not in the paper): ")
        if len(set(square.values())) == 1:
            notes.append(what + ", ".join(next(iter(square.values()))) + ", in every tracked row.")
        else:
            notes.append(what + ", ".join(f"{name} ({', '.join(c) or 'none'})"
                                          for name, c in square.items()) + ".")
    dedup = [name for name, r in refinements.items() if r.duplicate_inside is not None]
    if dedup:
        notes.append("A kept track's boxes mostly inside a larger box of another track are "
                     "dropped (not in the paper): " + ", ".join(dedup) + ".")
    if any(m.labels == "kalman" for m in cfg.methods):
        notes.append("'Kalman tracker' is an AB3DMOT-style constant-velocity tracker whose tracks "
                     "go through FAST3D's refinement; it stands in for DREAMING in Table 3.")
    notes.append(f"Stage seconds are those of the invocation that computed each stage; this "
                 f"invocation took {seconds / 60:.1f} min.")
    return notes


def machine() -> str:
    try:
        import torch
        dev = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    except Exception:  # pragma: no cover
        dev = "torch unavailable"
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, {dev}"
