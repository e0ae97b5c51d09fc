"""The run report: markdown tables laid out like the paper's Tables 1-3, JSON, plots (Sec. 4.2-4.3).

Everything is rendered from one results dict (``results.json``, schema ``fast3d.run_results``)::

    {"schema": "fast3d.run_results", "schema_version": 1, "preset": str,
     "detectors": {head: {
         "methods": {name: {"metrics": M,
                            "cycles": [{"cycle": int, "metrics": M, "agreement": float|None,
                                        "num_labels": int}],              # self-training only
                            "stop_reason": str,
                            "pseudo_label_quality": {"cycle<k>": {stage: {"precision": %,
                                                     "recall": %, "count": int}}}}},
         "source_val": M | None}},
     "timings_s": {stage: seconds}, "total_seconds": float, "machine": str, "notes": [str]}

``M`` (metrics, percent, ``None`` where a class has no ground truth)::

    {"AP_3D" | "AP_BEV": {"strict" | "loose": {class: {"all" | "0-30" | "30-50" | "50-75": AP}}}}

with the IoU sets of the Waymo protocol (Sec. 4.1): strict 0.7 / 0.5 / 0.5 and loose 0.5 / 0.25 /
0.25 for vehicle / pedestrian / cyclist. Method names: ``SO``, ``FAST3D``, ``FS``, ``SN``,
``Naive ST``, ``Kalman tracker`` and ``FAST3D ...`` variants: the ablations and the `full`
preset's FAST3D variants, with x-y TTA for pedestrians and with the tightest TTA merge (whose
goals are checked too, :data:`GOAL_ROWS`).
"""

from __future__ import annotations

from pathlib import Path

from ..evaluation.waymo import LOOSE_IOU, STRICT_IOU
from ..records import CLASS_NAMES
from .config import FAST3D_TIGHTEST, FAST3D_XY_PEDESTRIANS
from .stages import atomic_write_json, atomic_write_text

SCHEMA = "fast3d.run_results"
SCHEMA_VERSION = 1
IOU_SETS = {"strict": STRICT_IOU, "loose": LOOSE_IOU}   # Sec. 4.1
RANGES = ("0-30", "30-50", "50-75")  # metres, Sec. 4.1
#: closed-gap goals (percent): the paper's PointRCNN row of Table 1
GAP_GOALS = {"strict": {"Vehicle": 87.0, "Pedestrian": 62.0, "Cyclist": 66.0},
             "loose": {"Vehicle": 83.0, "Pedestrian": 51.0, "Cyclist": 92.0}}
DETECTOR_NAMES = {"center": "CenterPoint-style pillars", "anchor": "PointPillars-style anchors"}
BASELINE_ORDER = ("SO", "SN", "Kalman tracker", "Naive ST", "FAST3D")


def ap(m: dict | None, kind: str, iou: str, cls: str, rng: str = "all"):
    """One AP value (percent) or ``None``."""
    try:
        return m[kind][iou][cls][rng]
    except (KeyError, TypeError):
        return None


#: AP points FS must exceed SO by for a closed gap to be shown: below it the ratio is noise
MIN_GAP = 5.0


def closed_gap(so, x, fs, min_gap: float = MIN_GAP):
    """``100 * (x - so) / (fs - so)`` (Yang et al. 2021); ``None`` where undefined or not
    meaningful (``fs - so < min_gap`` AP points)."""
    if so is None or x is None or fs is None or fs - so < max(min_gap, 1e-9):
        return None
    return 100.0 * (x - so) / (fs - so)


def _f(v, pct: bool = False) -> str:
    if v is None:
        return "-"
    return f"{v:.1f} %" if pct else f"{v:.1f}"


def _methods(res: dict, head: str) -> dict:
    return res["detectors"][head]["methods"]


def table1(res: dict, kind: str = "AP_3D") -> str:
    """SO / FAST3D / FS / closed gap per class at both IoU sets (Table 1; ``kind`` AP_3D or
    AP_BEV)."""
    heads = list(res["detectors"])
    lines = ["| IoU | Class | " + " | ".join(f"SO ({h}) | FAST3D ({h}) | FS ({h}) | Closed gap ({h})"
                                             for h in heads) + " |",
             "|" + "---|" * (2 + 4 * len(heads))]
    for iou in ("strict", "loose"):
        for cls in CLASS_NAMES:
            row = [f"{IOU_SETS[iou][cls]}", cls]
            for h in heads:
                m = _methods(res, h)
                so, fa, fs = (ap(m.get(k, {}).get("metrics"), kind, iou, cls) for k in ("SO", "FAST3D", "FS"))
                row += [_f(so), _f(fa), _f(fs), _f(closed_gap(so, fa, fs), True)]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def table2(res: dict) -> str:
    """FAST3D AP_3D by range per class at both IoU sets (Table 2)."""
    heads = list(res["detectors"])
    lines = ["| IoU | Class | " + " | ".join(f"{r} m ({h})" for h in heads for r in RANGES) + " |",
             "|" + "---|" * (2 + 3 * len(heads))]
    for iou in ("strict", "loose"):
        for cls in CLASS_NAMES:
            row = [f"{IOU_SETS[iou][cls]}", cls]
            for h in heads:
                m = _methods(res, h).get("FAST3D", {}).get("metrics")
                row += [_f(ap(m, "AP_3D", iou, cls, r)) for r in RANGES]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _method_order(methods: dict) -> list[str]:
    first = [k for k in BASELINE_ORDER if k in methods]
    rest = [k for k in methods if k not in first and k != "FS"]
    return first + rest + (["FS"] if "FS" in methods else [])


def table3(res: dict, head: str) -> str:
    """Methods compared: Vehicle AP_BEV / AP_3D by range at IoU 0.7 and 0.5 (Table 3)."""
    methods = _methods(res, head)
    lines = ["| Method | " + " | ".join(f"IoU {IOU_SETS[i]['Vehicle']} {r} m" for i in ("strict", "loose")
                                       for r in RANGES) + " |",
             "|---|" + "---|" * 6]
    for name in _method_order(methods):
        m = methods[name].get("metrics")
        cells = [f"{_f(ap(m, 'AP_BEV', i, 'Vehicle', r))} / {_f(ap(m, 'AP_3D', i, 'Vehicle', r))}"
                 for i in ("strict", "loose") for r in RANGES]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_all_classes(res: dict, head: str) -> str:
    """Every method, AP_3D over all ranges, every class at both IoU sets."""
    methods = _methods(res, head)
    cols = [(i, c) for i in ("strict", "loose") for c in CLASS_NAMES]
    lines = ["| Method | " + " | ".join(f"{c} @{IOU_SETS[i][c]}" for i, c in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for name in _method_order(methods):
        m = methods[name].get("metrics")
        lines.append(f"| {name} | " + " | ".join(_f(ap(m, "AP_3D", i, c)) for i, c in cols) + " |")
    return "\n".join(lines)


def table_cycles(res: dict, head: str) -> str:
    """AP_3D (all ranges) after each self-training cycle of every self-training method."""
    methods = _methods(res, head)
    cols = [(i, c) for i in ("strict", "loose") for c in CLASS_NAMES]
    lines = ["| Method | Cycle | Labels | Agreement | " +
             " | ".join(f"{c} @{IOU_SETS[i][c]}" for i, c in cols) + " |",
             "|---|---|---|---|" + "---|" * len(cols)]
    so = methods.get("SO", {}).get("metrics")
    if so:
        lines.append("| SO | 0 | - | - | " + " | ".join(_f(ap(so, "AP_3D", i, c)) for i, c in cols) + " |")
    for name, m in methods.items():
        for cyc in m.get("cycles", []):
            agr = cyc.get("agreement")
            lines.append(f"| {name} | {cyc['cycle']} | {cyc.get('num_labels', '-')} | "
                         f"{'-' if agr is None else f'{agr:.3f}'} | " +
                         " | ".join(_f(ap(cyc.get("metrics"), "AP_3D", i, c)) for i, c in cols) + " |")
    return "\n".join(lines)


def table_pseudo_labels(res: dict, head: str, method: str = "FAST3D") -> str:
    """Pseudo-label precision / recall per stage and cycle (against target training GT, loose IoU
    set: 0.5 / 0.25 / 0.25)."""
    q = _methods(res, head).get(method, {}).get("pseudo_label_quality") or {}
    lines = ["| Cycle | Stage | Boxes | Precision 3D | Recall 3D | Precision BEV | Recall BEV |",
             "|---|---|---|---|---|---|---|"]
    for cyc, stages in q.items():
        for stage, v in stages.items():
            lines.append(f"| {cyc} | {stage} | {v.get('count', '-')} | {_f(v.get('precision'))} | "
                         f"{_f(v.get('recall'))} | {_f(v.get('precision_bev'))} | "
                         f"{_f(v.get('recall_bev'))} |")
    return "\n".join(lines)


#: rows the goals are checked for: the paper's FAST3D and, where a run has them, the `full`
#: preset's variants with x-y TTA for pedestrians and with the tightest TTA merge (not in the
#: paper)
GOAL_ROWS = ("FAST3D", FAST3D_XY_PEDESTRIANS.name, FAST3D_TIGHTEST.name)


def goal_checks(res: dict) -> list[str]:
    """One line per goal of issue 9 and row of :data:`GOAL_ROWS`: met or missed, and by how much."""
    out = []
    for h in res["detectors"]:
        m = _methods(res, h)
        for row in (r for r in GOAL_ROWS if r == "FAST3D" or r in m):
            who = f"{h}, " + ("" if row == "FAST3D" else f"{row}, ")
            out += _gap_goals(m, row, who)
            fa = m.get(row, {}).get("metrics")
            for base in ("Naive ST", "Kalman tracker", "SN"):
                if base not in m:
                    continue
                sets = ("strict",) if base == "SN" else ("strict", "loose")
                lost = [f"{c}@{IOU_SETS[i][c]} ({_f(ap(fa, 'AP_3D', i, c))} vs "
                        f"{_f(ap(m[base]['metrics'], 'AP_3D', i, c))})"
                        for i in sets for c in CLASS_NAMES
                        if (ap(fa, "AP_3D", i, c) or 0.0) <= (ap(m[base]["metrics"], "AP_3D", i, c) or 0.0)
                        and ap(m[base]["metrics"], "AP_3D", i, c) is not None]
                out.append(f"- {h}, {row} beats {base} in every class" +
                           (" at IoU 0.7/0.5" if base == "SN" else " at both IoU sets") + ": " +
                           ("**met**" if not lost else "**missed** in " + ", ".join(lost)))
    return out


def _gap_goals(m: dict, row: str, who: str) -> list[str]:
    out = []
    for iou in ("strict", "loose"):
        for cls in CLASS_NAMES:
            so, fa, fs = (ap(m.get(k, {}).get("metrics"), "AP_3D", iou, cls) for k in ("SO", row, "FS"))
            gap, goal = closed_gap(so, fa, fs), GAP_GOALS[iou][cls]
            what = f"- {who}{cls} AP_3D@{IOU_SETS[iou][cls]}"
            if "FS" not in m:
                out.append(f"{what}: no FS model in this run: "
                           f"closed gap not measurable, goal >= {goal:.0f} % **not shown**")
            elif so is None or fs is None:
                out.append(f"{what}: no ground truth of this "
                           f"class in the validation sequences: goal >= {goal:.0f} % **not shown**")
            elif gap is None:
                out.append(f"{what}: closed gap not measurable "
                           f"(SO {_f(so)}, FS {_f(fs)}: FS is not {MIN_GAP:.0f} AP points above SO): "
                           f"goal >= {goal:.0f} % **not shown**")
            else:
                ok = "met" if gap >= goal else f"missed by {goal - gap:.1f} points"
                out.append(f"{what}: closed gap {gap:.1f} % (goal >= {goal:.0f} %): **{ok}**")
    return out


def render_markdown(res: dict, plots: dict[str, str] | None = None) -> str:
    """The whole report as markdown (``plots``: name -> file name relative to the report)."""
    plots = plots or {}
    heads = list(res["detectors"])
    parts = [f"# FAST3D run report: preset `{res.get('preset', '?')}`", "",
             f"Machine: {res.get('machine', 'unknown')}. Time: "
             f"{sum(res.get('timings_s', {}).values()) / 60:.1f} min summed over stages, "
             f"{res.get('total_seconds', 0.0) / 60:.1f} min in the last invocation. "
             "AP in percent on the held-out target "
             "validation sequences, front view (+-45 deg), Waymo protocol (Sec. 4.1).", ""]
    for note in res.get("notes", []):
        parts.append(f"> {note}")
    parts += ["", "## Table 1: SO / FAST3D / FS and the closed gap (AP_3D)", "",
              f"Closed gap = (FAST3D - SO) / (FS - SO); '-' where FS is less than {MIN_GAP:.0f} AP "
              "points above SO (the ratio would be noise).", "", table1(res), "",
              "The same in AP_BEV (not in the paper's Table 1; it ignores errors in z and height):",
              "", table1(res, "AP_BEV"), "",
              "## Table 2: FAST3D AP_3D by range", "", table2(res), ""]
    for h in heads:
        parts += [f"## Table 3 ({h}): methods compared, vehicle AP_BEV / AP_3D by range", "",
                  table3(res, h), "", f"### All classes ({h}), AP_3D", "", table_all_classes(res, h), "",
                  f"### Self-training cycles ({h})", "", table_cycles(res, h), "",
                  f"### FAST3D pseudo-label quality ({h}), target training sequences", "",
                  table_pseudo_labels(res, h), ""]
        sv = res["detectors"][h].get("source_val")
        if sv:
            parts += [f"Source model on held-out *source* data ({h}), AP_3D strict: " +
                      ", ".join(f"{c} {_f(ap(sv, 'AP_3D', 'strict', c))}" for c in CLASS_NAMES), ""]
    parts += ["## Goals", ""] + goal_checks(res) + [""]
    for name, fname in plots.items():
        parts += [f"![{name}]({fname})", ""]
    if res.get("timings_s"):
        parts += ["## Stage timings", "", "| Stage | Seconds |", "|---|---|"]
        parts += [f"| {k} | {v:.1f} |" for k, v in res["timings_s"].items()] + [""]
    return "\n".join(parts)


def write_report(res: dict, out_dir: str | Path, bev: dict | None = None) -> Path:
    """Write ``results.json``, ``report.md`` and the plots into ``out_dir``; returns report path.

    ``bev``: optional ``{"points": (P, 2), "gt": (G, 7), "labels": (L, 7), "title": str}`` for
    the BEV picture of pseudo-labels against ground truth.
    """
    from . import plots as P

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    res = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, **res}
    atomic_write_json(out_dir / "results.json", res)
    made = {}
    for h in res["detectors"]:
        if P.plot_ap_per_cycle(res, h, out_dir / f"ap_per_cycle_{h}.png"):
            made[f"AP per cycle ({h})"] = f"ap_per_cycle_{h}.png"
        if P.plot_pseudo_label_quality(res, h, out_dir / f"pseudo_label_quality_{h}.png"):
            made[f"pseudo-label precision / recall per stage ({h})"] = f"pseudo_label_quality_{h}.png"
    if bev is not None:
        P.plot_bev(bev["points"], bev["gt"], bev["labels"], out_dir / "bev_pseudo_labels.png",
                   bev.get("title", ""))
        made["BEV: pseudo-labels vs ground truth"] = "bev_pseudo_labels.png"
    return atomic_write_text(out_dir / "report.md", render_markdown(res, made))
