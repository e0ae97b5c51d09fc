import json

import numpy as np
import pytest

from fast3d.records import CLASS_NAMES
from fast3d.self_training.report import (closed_gap, goal_checks, render_markdown, table1, table3,
                                         write_report)


def _m(base):
    """metrics dict with every AP equal to ``base`` (+1 per range bin)."""
    per = {"all": base, "0-30": base + 1, "30-50": base, "50-75": base - 1}
    return {k: {i: {c: dict(per) for c in CLASS_NAMES} for i in ("strict", "loose")}
            for k in ("AP_3D", "AP_BEV")}


def _results():
    cyc = [{"cycle": 1, "metrics": _m(40.0), "agreement": None, "num_labels": 10},
           {"cycle": 2, "metrics": _m(55.0), "agreement": 0.8, "num_labels": 12}]
    pq = {"cycle1": {"raw": {"precision": 30.0, "recall": 80.0, "count": 50, "precision_bev": 40.0, "recall_bev": 85.0},
                     "completed": {"precision": 85.0, "recall": 70.0, "count": 20}}}
    methods = {"SO": {"metrics": _m(10.0)},
               "FAST3D": {"metrics": _m(55.0), "cycles": cyc, "stop_reason": "reached max_cycles=2",
                          "pseudo_label_quality": pq},
               "Naive ST": {"metrics": _m(60.0), "cycles": cyc[:1]},
               "FS": {"metrics": _m(60.0)}}
    return {"preset": "test", "detectors": {"center": {"methods": methods, "source_val": _m(70.0)}},
            "timings_s": {"so": 1.0}, "total_seconds": 60.0, "machine": "test box"}


def test_closed_gap_known_values():
    assert closed_gap(10.0, 55.0, 60.0) == pytest.approx(90.0)
    assert closed_gap(10.0, 10.0, 60.0) == 0.0
    assert closed_gap(10.0, 12.0, 13.0) is None  # FS only 3 points above SO: not meaningful
    assert closed_gap(50.0, 55.0, 40.0) is None
    assert closed_gap(None, 1.0, 2.0) is None


def test_tables_contain_values():
    res = _results()
    t1 = table1(res)
    assert "90.0 %" in t1 and t1.count("\n") == 1 + 6
    t3 = table3(res, "center")
    rows = [r.split(" | ")[0] for r in t3.splitlines()[2:]]
    assert rows == ["| SO", "| Naive ST", "| FAST3D", "| FS"]  # paper order: baselines, ours, FS
    assert "11.0 / 11.0" in t3  # SO 0-30 m


def test_goal_checks_report_misses_honestly():
    lines = goal_checks(_results())
    vehicle_strict = [l for l in lines if "Vehicle AP_3D@0.7" in l][0]
    assert "90.0 %" in vehicle_strict and "met" in vehicle_strict
    cyc_loose = [l for l in lines if "Cyclist AP_3D@0.25" in l][0]
    assert "missed by 2.0 points" in cyc_loose
    naive = [l for l in lines if "Naive ST" in l][0]
    assert "**missed**" in naive  # FAST3D 55 < naive 60
    assert not any("horizontal" in l for l in lines)  # no variant row in this run


@pytest.mark.parametrize("row", ["FAST3D_XY_PEDESTRIANS", "FAST3D_TIGHTEST"])
def test_goal_checks_cover_the_variant_rows(row):
    import fast3d.self_training.config as C
    name = getattr(C, row).name
    res = _results()
    res["detectors"]["center"]["methods"][name] = {"metrics": _m(61.0)}
    lines = [l for l in goal_checks(res) if name in l]
    assert len(lines) == 6 + 1  # every closed-gap cell and the naive comparison
    assert "Vehicle AP_3D@0.7: closed gap 102.0 %" in lines[0] and "met" in lines[0]
    assert lines[-1].endswith("beats Naive ST in every class at both IoU sets: **met**")


def test_write_report_files(tmp_path):
    bev = {"points": np.random.default_rng(0).uniform(0, 40, (500, 3)),
           "gt": np.array([[10, 0, 0, 4, 2, 1.5, 0.3]]), "labels": np.array([[10.3, 0, 0, 4, 2, 1.5, 0.3]])}
    path = write_report(_results(), tmp_path, bev=bev)
    text = path.read_text()
    for name in ("ap_per_cycle_center.png", "pseudo_label_quality_center.png", "bev_pseudo_labels.png"):
        assert (tmp_path / name).stat().st_size > 1000 and name in text
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["schema"] == "fast3d.run_results" and data["schema_version"] == 1
    assert "Table 1" in text and "Table 3" in text and "## Goals" in text


def test_render_missing_methods():
    res = {"detectors": {"anchor": {"methods": {"SO": {"metrics": _m(5.0)}}}}}
    text = render_markdown(res)
    assert "not measurable" in text  # no FS: closed gap cannot be shown
