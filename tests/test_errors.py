"""The user-facing errors survive pickling (they cross process boundaries in parallel runs)."""

import pickle

from fast3d.errors import ConfigError, DataError


def test_errors_pickle_round_trip():
    e = pickle.loads(pickle.dumps(DataError("/data/seq.npz", "3 flow vectors for 5 points")))
    assert isinstance(e, DataError) and str(e) == "/data/seq.npz: 3 flow vectors for 5 points"
    assert e.problem == "3 flow vectors for 5 points" and e.path.name == "seq.npz"
    assert str(pickle.loads(pickle.dumps(DataError(None, "no path")))) == "no path"
    assert str(pickle.loads(pickle.dumps(ConfigError("bad value")))) == "bad value"
