"""``fast3d flow``: writes a flow folder, resumes, refuses to mix estimators; real AV2 pair."""

import numpy as np
import pytest

from fast3d.cli.main import main
from fast3d.data.api import Dataset
from fast3d.flow import open_flow_folder

from test_io_interface import _Seq


class _DS(Dataset):
    def __init__(self, root):
        self.root = root

    def sequence_ids(self):
        return ["toy"]

    def sequence(self, sid):
        return _Seq(4)


def test_cli_writes_resumes_and_refuses_mixing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("fast3d.data.open_dataset", lambda root, fmt="auto": _DS(root))
    out = tmp_path / "flow"
    args = ["flow", "--data", str(tmp_path), "--out", str(out), "--estimator", "nn", "--no-progress"]
    assert main(args + ["--backward"]) == 0
    folder = open_flow_folder(out)
    assert folder.frame_indices("toy") == [0, 1, 2]
    assert folder.frame_indices("toy", "backward") == [1, 2, 3]
    assert folder.config()["estimator"] == "nn"
    assert "6 frames written" in capsys.readouterr().out
    folder.path("toy", 1).unlink()
    assert main(args) == 0
    assert "1 frames written" in capsys.readouterr().out
    assert len(folder.read("toy", 1)) == 300
    assert main(["flow", "--data", str(tmp_path), "--out", str(out), "--estimator", "zero"]) == 2
    assert "another config" in capsys.readouterr().err


def test_av2_pair_end_to_end(av2_root, tmp_path):
    """The real Argoverse 2 pair: ICP flow through the CLI, three-way EPE within the goal."""
    av2 = pytest.importorskip("fast3d.data.av2")
    from fast3d.evaluation.flow_metrics import three_way_epe

    out = tmp_path / "flow"
    assert main(["flow", "--data", str(av2_root), "--out", str(out), "--no-progress"]) == 0
    seq = av2.open_av2(av2_root).sequence(av2.open_av2(av2_root).sequence_ids()[0])
    gt, frame = seq.flow(0), seq.frame(0)
    pred = open_flow_folder(out).read(seq.sequence_id, 0)
    p = frame.xyz
    close = ~gt.is_ground & (np.abs(p[:, 0]) <= 50) & (np.abs(p[:, 1]) <= 50)
    epe = three_way_epe(pred, gt, gt.instance_ids >= 0, mask=close)
    assert epe["n_fd"] > 500
    assert epe["three_way"] <= 0.10 and epe["bs"] < 0.03


def test_cli_processes_write_the_same_files(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("fast3d.data.open_dataset", lambda root, fmt="auto": _DS(root))
    files = {}
    for n in ("1", "2"):
        out = tmp_path / f"flow{n}"
        assert main(["flow", "--data", str(tmp_path), "--out", str(out), "--estimator", "nn",
                     "--backward", "--no-progress", "--processes", n]) == 0
        assert "6 frames written" in capsys.readouterr().out
        files[n] = {p.relative_to(out): p.read_bytes() for p in out.rglob("*.npz")}
    assert len(files["1"]) == 6 and files["1"] == files["2"]
    assert main(["flow", "--data", str(tmp_path), "--out", str(tmp_path / "x"),
                 "--processes", "0"]) == 2
    assert "--processes must be >= 1" in capsys.readouterr().err
