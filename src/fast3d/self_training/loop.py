"""The self-training cycle (Sec. 3.4): pseudo-label -> re-train -> repeat until convergence.

FAST3D re-trains the detector on the individual boxes of its refined tracks, with the unchanged
detection loss and the standard augmentations, for 4 epochs per cycle with Adam at 3e-4 (here
1e-3 by default, see :attr:`~fast3d.self_training.config.SelfTrainingConfig.lr`), and repeats
until convergence (2 cycles for PointRCNN, 3 for PV-RCNN; Sec. 4.1). No source data and
no target labels are used.

The paper does not say how convergence is decided. Target labels are off limits, so the rule
here is label-free: the pseudo-labels a cycle produces are compared with the previous cycle's
(:func:`pseudo_label_agreement`, F1 of class-aware one-to-one BEV matches); once they agree to
:attr:`~fast3d.self_training.config.SelfTrainingConfig.converged_agreement`, another cycle would
train on (nearly) the same labels and is skipped.

:func:`self_train` is the cycle logic as a pure core: the expensive steps (pseudo-labelling,
training, evaluation) come in as callables, so the run harness can cache them on disk and the
tests can pass cheap fakes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from scipy.optimize import linear_sum_assignment

from ..geometry import iou_bev
from ..records import Boxes
from .config import SelfTrainingConfig

#: pseudo-labels of the target training data: one ``list[Boxes]`` (per frame) per sequence
Labels = Sequence[Sequence[Boxes]]


def _matches(a: Boxes, b: Boxes, iou_thr: float) -> int:
    if len(a) == 0 or len(b) == 0:
        return 0
    iou = iou_bev(a.boxes, b.boxes)  # (N, M)
    iou[a.classes[:, None] != b.classes[None, :]] = 0.0
    r, c = linear_sum_assignment(-iou)
    return int((iou[r, c] >= iou_thr).sum())


def pseudo_label_agreement(prev: Labels, cur: Labels, iou_thr: float = 0.5) -> float:
    """F1 agreement of two pseudo-label sets of the same frames, in ``[0, 1]``.

    ``2 * matches / (|prev| + |cur|)`` over all frames, where matches are one-to-one (Hungarian),
    same-class, BEV IoU >= ``iou_thr``. Two empty sets agree fully (1.0).

    Raises:
        ValueError: the two sets do not cover the same sequences and frames.
    """
    if len(prev) != len(cur):
        raise ValueError(f"pseudo-label sets cover {len(prev)} and {len(cur)} sequences")
    m = n = 0
    for s, (pa, pb) in enumerate(zip(prev, cur)):
        if len(pa) != len(pb):
            raise ValueError(f"sequence {s}: {len(pa)} and {len(pb)} frames of pseudo-labels")
        for a, b in zip(pa, pb):
            m += _matches(a, b, iou_thr)
            n += len(a) + len(b)
    return 1.0 if n == 0 else 2.0 * m / n


def should_stop(trained_cycles: int, agreement: float | None, cfg: SelfTrainingConfig
                ) -> tuple[bool, str]:
    """The convergence rule, decided before training cycle ``trained_cycles + 1``.

    Args:
        trained_cycles: cycles already trained.
        agreement: agreement of the new pseudo-labels with the previous cycle's (``None`` for
            the first cycle).
    Returns:
        ``(stop, reason)``.
    """
    if trained_cycles >= cfg.max_cycles:
        return True, f"reached max_cycles={cfg.max_cycles}"
    if trained_cycles < cfg.min_cycles or agreement is None:
        return False, ""
    if agreement >= cfg.converged_agreement:
        return True, (f"converged: pseudo-labels agree with the previous cycle's at F1 "
                      f"{agreement:.3f} >= {cfg.converged_agreement}")
    return False, ""


@dataclass
class CycleRecord:
    """What one cycle produced (kept for the report)."""

    cycle: int
    """1-based cycle number"""
    model: Any
    """the model trained in this cycle (whatever ``train`` returns, e.g. a run folder)"""
    num_labels: int
    """pseudo-labels (boxes) trained on"""
    agreement: float | None
    """F1 agreement of this cycle's pseudo-labels with the previous cycle's"""
    metrics: dict = field(default_factory=dict)
    """evaluation of the cycle's model (target validation; for the report only)"""


@dataclass
class SelfTrainingResult:
    """All cycles and why the loop stopped."""

    cycles: list[CycleRecord]
    stop_reason: str

    @property
    def final_model(self) -> Any:
        return self.cycles[-1].model if self.cycles else None


def self_train(initial_model: Any,
               make_labels: Callable[[Any, int], Labels],
               train: Callable[[Any, Labels, int], Any],
               evaluate: Callable[[Any, int], dict] | None,
               cfg: SelfTrainingConfig,
               on_cycle: Callable[[CycleRecord], None] | None = None) -> SelfTrainingResult:
    """Run self-training cycles until the convergence rule or ``max_cycles`` stops them.

    Args:
        initial_model: the source model.
        make_labels: ``(model, cycle) -> labels`` pseudo-labels of the target training data from
            ``model`` (cycle is 1-based: the labels cycle ``cycle`` trains on).
        train: ``(model, labels, cycle) -> new model``, re-training from ``model``.
        evaluate: ``(model, cycle) -> metrics`` or ``None``; never feeds back into the loop.
        cfg: cycles, convergence rule.
        on_cycle: called after each cycle (progress, checkpointing).
    Returns:
        :class:`SelfTrainingResult`; at least ``min_cycles`` cycles are trained, unless a cycle
        has no pseudo-labels at all (then the loop stops and says so).
    """
    model, prev, cycles = initial_model, None, []
    reason = ""
    while True:
        labels = make_labels(model, len(cycles) + 1)
        if not any(len(b) for seq in labels for b in seq):
            reason = (f"no pseudo-labels for cycle {len(cycles) + 1}: the model has no detection "
                      "above the confidence threshold, nothing to train on")
            break
        agreement = None if prev is None else pseudo_label_agreement(prev, labels, cfg.agreement_iou)
        stop, reason = should_stop(len(cycles), agreement, cfg)
        if stop:
            break
        model = train(model, labels, len(cycles) + 1)
        rec = CycleRecord(len(cycles) + 1, model, sum(len(b) for seq in labels for b in seq),
                          agreement, evaluate(model, len(cycles) + 1) if evaluate else {})
        cycles.append(rec)
        if on_cycle:
            on_cycle(rec)
        prev = labels
        if len(cycles) >= cfg.max_cycles:
            reason = f"reached max_cycles={cfg.max_cycles}"
            break
    return SelfTrainingResult(cycles, reason)
