"""Flow folders (format, atomic writes, bad files) and flow of whole sequences."""

import numpy as np
import pytest

from fast3d.data.api import Sequence
from fast3d.errors import ConfigError, DataError
from fast3d.flow import (GroundConfig, NNFlowConfig, estimate_sequence_flow, make_estimator,
                         open_flow_folder, read_flow, write_flow)
from fast3d.flow.io import SCHEMA_VERSION
from fast3d.records import Flow, Frame


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    f = Flow(rng.normal(size=(50, 3)), rng.random(50) > 0.2, 0.1, np.arange(50) % 3 - 1,
             rng.random(50) > 0.5, "seq/000003")
    p = write_flow(tmp_path / "a" / "000003.npz", f)
    g = read_flow(p)
    np.testing.assert_array_equal(g.flow, f.flow)
    np.testing.assert_array_equal(g.valid, f.valid)
    np.testing.assert_array_equal(g.instance_ids, f.instance_ids)
    np.testing.assert_array_equal(g.is_ground, f.is_ground)
    assert g.dt == 0.1 and g.frame_id == "seq/000003"
    h = read_flow(write_flow(tmp_path / "b.npz", Flow(np.zeros((0, 3)))))
    assert len(h) == 0 and h.is_ground is None
    assert not list(tmp_path.rglob("*.tmp"))


def test_bad_files(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        read_flow(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DataError, match="junk.npz"):
        read_flow(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(DataError, match="not a fast3d.flow file"):
        read_flow(tmp_path / "other.npz")
    np.savez(tmp_path / "new.npz", schema=np.array("fast3d.flow"),
             schema_version=np.array(SCHEMA_VERSION + 1))
    with pytest.raises(DataError, match="newer"):
        read_flow(tmp_path / "new.npz")
    np.savez(tmp_path / "shape.npz", schema=np.array("fast3d.flow"), schema_version=np.array(1),
             flow=np.zeros((4, 2)), valid=np.ones(4, bool), dt=np.array(0.1), frame_id=np.array("x"))
    with pytest.raises(DataError, match=r"shape.npz: Flow.flow must be \(N, 3\)"):
        read_flow(tmp_path / "shape.npz")
    (tmp_path / "file").write_text("x")
    with pytest.raises(DataError, match="not a folder"):
        open_flow_folder(tmp_path / "file")


def test_folder_layout(tmp_path):
    folder = open_flow_folder(tmp_path / "out")
    assert folder.sequence_ids() == [] and folder.read("s", 0) is None
    folder.write("s", 2, Flow(np.zeros((3, 3))))
    folder.write("s", 0, Flow(np.zeros((3, 3))))
    folder.write("s", 1, Flow(np.zeros((3, 3))), "backward")
    assert (tmp_path / "out" / "s" / "000002.npz").exists()
    assert (tmp_path / "out" / "s" / "backward" / "000001.npz").exists()
    assert folder.sequence_ids() == ["s"]
    assert folder.frame_indices("s") == [0, 2] and folder.frame_indices("s", "backward") == [1]
    with pytest.raises(DataError):
        folder.path("../evil", 0)


class _Seq(Sequence):
    """A sequence of shifted copies of one cloud, counting frame reads."""

    def __init__(self, n):
        self.sequence_id, self.n, self.reads = "toy", n, 0
        self.pts = np.random.default_rng(0).uniform(-5, 5, (300, 3)).astype(np.float32)

    def __len__(self):
        return self.n

    def frame(self, i):
        self.reads += 1
        pose = np.eye(4)
        pose[0, 3] = i * 0.5                      # ego drives; the world is static
        return Frame(self.pts - np.float32([i * 0.5, 0, 0]), pose, i * 0.1, self.sequence_id, i)


def test_sequence_flow_forward_backward_and_progress():
    seq = _Seq(5)
    ticks = []
    flows = list(estimate_sequence_flow(seq, make_estimator("zero"), ticks.append))
    assert [f.frame_id for f in flows] == [f"toy/{i:06d}" for i in range(4)]
    assert len(ticks) == 4 and seq.reads == 5               # each frame read once
    seq_b = _Seq(5)
    nn = make_estimator("nn", NNFlowConfig(ground=GroundConfig(method="none")))
    back = list(estimate_sequence_flow(seq_b, nn, direction="backward"))
    assert [f.frame_id for f in back] == [f"toy/{i:06d}" for i in range(1, 5)]
    assert seq_b.reads == 5
    assert np.abs(back[0].flow).max() < 1e-5                 # static world, ego moved
    part = list(estimate_sequence_flow(_Seq(5), make_estimator("zero"), indices=[1, 3]))
    assert [f.frame_id for f in part] == ["toy/000001", "toy/000003"]
    with pytest.raises(ConfigError, match="no forward partner"):
        list(estimate_sequence_flow(_Seq(5), make_estimator("zero"), indices=[4]))
    with pytest.raises(ConfigError):
        list(estimate_sequence_flow(_Seq(5), make_estimator("zero"), direction="up"))


class _MovingSeq(Sequence):
    """A static street of points and a car-sized block driving through it; frame ``bad`` is
    unreadable (picklable, for worker processes)."""

    def __init__(self, sid, n, bad=None):
        self.sequence_id, self.n, self.bad = sid, n, bad
        rng = np.random.default_rng(len(sid))
        self.world = np.concatenate([rng.uniform([-20, -10, -1.7], [20, 10, 1], (3000, 3)),
                                     rng.uniform([-2, -0.8, -1.5], [2, 0.8, 0], (600, 3))])

    def __len__(self):
        return self.n

    def frame(self, i):
        if i == self.bad:
            raise DataError(f"/data/{self.sequence_id}/{i:06d}.npz", "not a zip file")
        pts = self.world.copy()
        pts[3000:, 0] += 1.2 * i                  # 12 m/s at 10 Hz
        pose = np.eye(4)
        pose[0, 3] = 0.3 * i
        return Frame((pts - pose[:3, 3]).astype(np.float32), pose, 0.1 * i, self.sequence_id, i)


def _folder_bytes(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.npz"))}


@pytest.mark.parametrize("name", ["icp", "nn"])
def test_write_flows_in_processes_writes_the_same_bytes_as_one(tmp_path, name):
    from fast3d.flow.interface import write_flows
    jobs = [(_MovingSeq("a", 6), "forward", [0, 1, 2, 3, 4]),
            (_MovingSeq("b", 4), "backward", [1, 2, 3]), (_MovingSeq("c", 3), "forward", [])]
    ticks = {1: [], 2: []}
    for w in (1, 2):
        n = write_flows(open_flow_folder(tmp_path / str(w)), jobs, make_estimator(name), w,
                        ticks[w].append)
        assert n == 8 and sum(ticks[w]) == 8
    one, two = _folder_bytes(tmp_path / "1"), _folder_bytes(tmp_path / "2")
    assert len(one) == 8 and one == two
    assert len(ticks[2]) >= 2                         # it was split across the workers
    moving = read_flow(tmp_path / "2" / "a" / "000002.npz")
    if name == "icp":                                 # real work was done: the block moves
        assert np.abs(moving.flow[3000:, 0]).mean() > 0.5 * np.abs(moving.flow[:3000, 0]).mean() + 0.5


def test_write_flows_worker_error_names_the_frame_and_keeps_what_was_written(tmp_path):
    from fast3d.flow.interface import write_flows
    folder = open_flow_folder(tmp_path)
    jobs = [(_MovingSeq("good", 4), "forward", [0, 1, 2]),
            (_MovingSeq("bad", 4, bad=2), "forward", [0, 1, 2])]
    with pytest.raises(DataError, match=r"/data/bad/000002.npz: not a zip file"):
        write_flows(folder, jobs, make_estimator("nn"), workers=2)
    assert folder.frame_indices("good") == [0, 1, 2]
    assert folder.frame_indices("bad") == [0]          # frame 0 -> 1 was done before the error
    with pytest.raises(ConfigError, match="workers must be >= 1"):
        write_flows(folder, jobs, make_estimator("nn"), workers=0)
