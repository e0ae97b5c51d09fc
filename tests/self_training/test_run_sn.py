"""The SN baseline inside the run harness: what it trains on (training itself is stubbed)."""

import numpy as np
import pytest

from fast3d.baselines import mean_sizes
from fast3d.self_training import run as R
from fast3d.self_training.config import RunConfig

synthetic = pytest.importorskip("fast3d.pseudo_labeling.synthetic")


class _Seq:
    def __init__(self, frames, sid):
        self.frames, self.sequence_id = frames, sid

    def __len__(self):
        return len(self.frames)

    def frame(self, i):
        return self.frames[i]


def _scaled(frames, k):
    from dataclasses import replace
    return [replace(f, boxes=f.boxes.with_(boxes=f.boxes.boxes * np.array([1, 1, 1, k, k, k, 1])))
            for f in frames]


def test_sn_trains_on_source_resized_to_target_sizes(tmp_path, monkeypatch):
    src, _ = synthetic.toy_sequence(num_frames=3, num_objects=4, seed=1)
    tgt = _scaled(synthetic.toy_sequence(num_frames=3, num_objects=4, seed=1)[0], 1.2)
    run = R.Run(RunConfig(), tmp_path, log=lambda m: None, progress=False)
    splits = {"source_train": [_Seq(src, "s")], "target_train": [_Seq(tgt, "t")]}
    monkeypatch.setattr(R.Run, "split", lambda self, name: splits[name])
    monkeypatch.setattr(R.Run, "train_cfg", lambda self, head: "cfg")
    seen = {}

    def train_stage(self, name, samples, cfg, init_from=None):
        seen["name"], seen["samples"] = name, list(samples)
        return tmp_path / "model"
    monkeypatch.setattr(R.Run, "train_stage", train_stage)
    monkeypatch.setattr(R.Run, "eval_stage", lambda self, name, model: {"AP_3D": {}})
    out = run.statistical_normalization("center")
    assert seen["name"] == "center/sn/train" and len(seen["samples"]) == 3
    got = mean_sizes(b for _, b in seen["samples"])
    want = mean_sizes(f.boxes for f in tgt)
    for c in got:
        np.testing.assert_allclose(got[c], want[c], rtol=1e-6)
    assert set(out["size_deltas"]) == set(got)
    # the points moved with the boxes: the frames differ from the source frames
    assert not np.allclose(seen["samples"][0][0].points, src[0].points)


def test_an_sn_model_named_later_does_not_reuse_an_sn_trained_in_the_run(tmp_path, monkeypatch):
    """A folder whose SN was trained in the run, then extended with an SN model to import: the
    finished train stage holds the other model, so the run refuses instead of scoring it."""
    from fast3d.errors import Fast3DError
    run = R.Run(RunConfig(statistical_normalization=True, statistical_normalization_model=str(tmp_path / "user")),
                tmp_path / "run", log=lambda m: None, progress=False)
    run.store.run("center/sn/train", lambda d: {"model": "center/sn/train/model"})  # trained here
    monkeypatch.setattr(R.Run, "eval_stage", lambda self, name, model: {"AP_3D": {}})
    with pytest.raises(Fast3DError, match="not imported from"):
        run.statistical_normalization("center")
