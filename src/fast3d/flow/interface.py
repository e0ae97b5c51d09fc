"""One interface for every scene-flow estimator, and flow of whole sequences (Sec. 3.2).

FAST3D propagates boxes with the mean flow of their points (Sec. 3.2); any estimator that maps
two frames to per-point world-frame flow can serve. Estimators are chosen by one explicit table,
:data:`ESTIMATORS` (name -> (class, config class)).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Protocol, runtime_checkable

from ..data.api import Sequence
from ..errors import ConfigError
from ..records import Flow, Frame
from .config import ICPFlowConfig, NNFlowConfig, ZeroFlowConfig
from .estimators import ICPFlowEstimator, NNFlowEstimator, ZeroFlowEstimator


@runtime_checkable
class FlowEstimator(Protocol):
    """Anything that estimates the scene flow of one frame towards another."""

    def estimate(self, frame_t: Frame, frame_next: Frame) -> Flow:
        """Flow of every point of ``frame_t`` (same length and order as ``frame_t.points``),
        world frame, ego motion removed (the static world has zero flow), using the frames'
        sensor->world poses."""
        ...


#: estimator name -> (implementation, its config dataclass)
ESTIMATORS: dict[str, tuple[type, type]] = {
    "icp": (ICPFlowEstimator, ICPFlowConfig),
    "nn": (NNFlowEstimator, NNFlowConfig),
    "zero": (ZeroFlowEstimator, ZeroFlowConfig),
}

#: the default estimator
DEFAULT_ESTIMATOR = "icp"


def make_estimator(name: str = DEFAULT_ESTIMATOR, cfg=None, workers: int = 1) -> FlowEstimator:
    """Build an estimator by name.

    Args:
        name: a key of :data:`ESTIMATORS`.
        cfg: its config (the matching dataclass), or ``None`` for the defaults.
        workers: threads for KD-tree queries.
    Raises:
        ConfigError: unknown name or a config of the wrong type.
    """
    if name not in ESTIMATORS:
        raise ConfigError(f"unknown flow estimator {name!r}; known: {sorted(ESTIMATORS)}")
    impl, cfg_type = ESTIMATORS[name]
    if cfg is not None and not isinstance(cfg, cfg_type):
        raise ConfigError(f"estimator {name!r} needs a {cfg_type.__name__}, got {type(cfg).__name__}")
    return impl(cfg, workers=workers)


def estimate_sequence_flow(sequence: Sequence, estimator: FlowEstimator,
                           progress: Callable[[int], object] | None = None,
                           indices: Iterable[int] | None = None,
                           direction: str = "forward") -> Iterator[Flow]:
    """Flow of the frames of a sequence, lazily, one frame pair in memory at a time.

    Args:
        sequence: the frames.
        estimator: any :class:`FlowEstimator`.
        progress: called with ``1`` after each frame (e.g. a tqdm bar's ``update``).
        indices: frames to estimate, increasing (default: all that have a partner frame:
            ``0 .. n-2`` forward, ``1 .. n-1`` backward).
        direction: ``"forward"`` (frame ``i`` towards ``i + 1``) or ``"backward"`` (towards
            ``i - 1``, used by FAST3D's backward completion, Sec. 3.3).
    Yields:
        one :class:`~fast3d.records.Flow` per index, in order.
    """
    if direction not in ("forward", "backward"):
        raise ConfigError(f"direction must be forward or backward, got {direction!r}")
    n = len(sequence)
    step = 1 if direction == "forward" else -1
    valid = range(0, n - 1) if step == 1 else range(1, n)
    idx = list(valid if indices is None else indices)
    for i in idx:
        if i not in valid:
            raise ConfigError(f"sequence {sequence.sequence_id}: frame {i} has no {direction} partner")
    frames: dict[int, Frame] = {}
    for pos, i in enumerate(idx):
        for j in (i, i + step):
            if j not in frames:
                frames[j] = sequence.frame(j)
        flow = estimator.estimate(frames[i], frames[i + step])
        nxt = idx[pos + 1] if pos + 1 < len(idx) else None      # keep what the next pair needs
        for j in [j for j in frames if nxt is None or j not in (nxt, nxt + step)]:
            del frames[j]
        if progress is not None:
            progress(1)
        yield flow


#: most consecutive frame pairs one worker process estimates per task (a task reloads and
#: re-prepares the first frame of its pair run: at most 1 in 16 extra where the pieces are
#: this long, and what is in flight stays small)
PIECE_FRAMES = 16


def _pieces(jobs: list[tuple[Sequence, str, list[int]]], workers: int):
    """``jobs`` cut into runs of consecutive pairs, each of at most :data:`PIECE_FRAMES` and of
    about the total over ``workers`` (so that every worker gets work where there is enough)."""
    total = sum(len(idx) for _, _, idx in jobs)
    size = max(1, min(PIECE_FRAMES, -(-total // max(1, workers))))
    for seq, direction, idx in jobs:
        for k in range(0, len(idx), size):
            yield seq, direction, list(idx[k:k + size])


_WORKER: dict = {}


def _init_flow_worker(estimator: FlowEstimator, root: str) -> None:
    """One core per worker process: numba's thread pool would only fight the other workers."""
    import numba
    numba.set_num_threads(1)
    from .io import open_flow_folder
    _WORKER.update(estimator=estimator, folder=open_flow_folder(root))


def _write_piece(seq: Sequence, direction: str, indices: list[int]) -> int:
    est, folder = _WORKER["estimator"], _WORKER["folder"]
    for i, flow in zip(indices, estimate_sequence_flow(seq, est, indices=indices,
                                                       direction=direction)):
        folder.write(seq.sequence_id, i, flow, direction)
    return len(indices)


def write_flows(folder, jobs: Iterable[tuple[Sequence, str, list[int]]],
                estimator: FlowEstimator, workers: int = 1,
                progress: Callable[[int], object] | None = None) -> int:
    """Estimate the flows of ``jobs`` (``(sequence, direction, frame indices)``) into a flow
    folder (:class:`~fast3d.flow.io.FlowFolder`), each frame written atomically as it is done.

    ``workers > 1`` runs that many processes (started by a fork server or spawned, each with one
    numba thread) on pieces of consecutive frames. Every built-in estimator draws its random
    numbers per frame, so the files are the same bytes as with one process (checked by the
    tests); a plugged-in estimator must be picklable and a function of its frame pair to be
    run so. An error in a worker (a corrupt frame) reaches the caller as itself; the frames
    written until then stay. ``progress(n)`` is called as frames are done. Returns the number of
    frames written.
    """
    jobs = [(seq, d, list(idx)) for seq, d, idx in jobs if len(idx)]
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    pieces = list(_pieces(jobs, workers)) if workers > 1 else []
    if len(pieces) < 2:
        done = 0
        for seq, d, idx in jobs:
            for i, flow in zip(idx, estimate_sequence_flow(seq, estimator, progress, idx, d)):
                folder.write(seq.sequence_id, i, flow, d)
                done += 1
        return done
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    done = 0
    with ProcessPoolExecutor(max_workers=min(workers, len(pieces)), mp_context=mp.get_context(method),
                             initializer=_init_flow_worker,
                             initargs=(estimator, str(Path(folder.root).resolve()))) as ex:
        try:
            futs = [ex.submit(_write_piece, *p) for p in pieces]
            for f in as_completed(futs):
                n = f.result()
                done += n
                if progress is not None:
                    progress(n)
        except BaseException:
            # the pieces not started are dropped; those running finish their frames (each
            # written atomically) before the error reaches the caller
            ex.shutdown(wait=True, cancel_futures=True)
            raise
    return done
