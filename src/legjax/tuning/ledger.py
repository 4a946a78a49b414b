"""What a tuning search spends, counted where the loss is evaluated, and the one rule every search
ranks its points by.

    with counting() as count:
        ...                                   # any tuner, population or derivative-free search
    count.rollouts(T_full, gradient_cost)     # rollout-equivalents of horizon T_full spent

Every evaluation of the tuning loss goes through `legjax.tuning.objective` (an `Objective` call,
its `losses`, or `start_metrics` for the start's and the normalising point's
ISEs), and each adds what it ran while a count is open: B rollouts of horizon T for each point,
loss evaluations and gradient evaluations apart (in a multi-process run, each process counts
the block of a population it evaluates, padding included). A gradient costs `gradient_cost` losses (a
measured ratio, `derivative_free.measure_gradient_cost`). The budget ledger of the optimizer study
reads these counts, so it holds what the code ran, not what a formula expects it to run.

Ranking: fewest rollouts diverged, then the lowest loss, a non-finite loss last (`rank_key`,
`order`); the gradient tuner's best point follows the same order (with its 0.1 % patience margin
on the loss, `Tuner.step`), and the multi-start search keeps only points with no diverged rollout
(`bounded_losses`).
"""

import contextlib
import threading
from collections.abc import Iterator

import jax
import numpy as np


def batch_size(keys) -> int:
    """Rollouts per loss evaluation: PRNG keys (B, 2), a PlantBatch or a ScenarioBatch."""
    return int((keys.keys if hasattr(keys, "keys") and not isinstance(keys, jax.Array) else keys).shape[0])


class Count:
    """Rollout-seconds (B rollouts of T s count B·T) evaluated while the count was open, by the
    thread that opened it (legjax.ahead's compiling thread evaluates nothing, and another thread's
    work is not this search's)."""

    def __init__(self):
        self.thread = threading.get_ident()
        self.loss_seconds = 0.0
        self.gradient_seconds = 0.0

    def rollouts(self, T_full: float, gradient_cost: float) -> float:
        """Rollout-equivalents of horizon T_full: losses at one each, gradients at gradient_cost."""
        return (self.loss_seconds + gradient_cost * self.gradient_seconds) / T_full


_OPEN: list[Count] = []


@contextlib.contextmanager
def counting() -> Iterator[Count]:
    """Count every evaluation of the tuning loss made until the block ends (counts may nest)."""
    count = Count()
    _OPEN.append(count)
    try:
        yield count
    finally:
        _OPEN.remove(count)


def add(kind: str, T: float, keys, points: int = 1) -> None:
    """Record an evaluation of `points` points on the rollouts `keys` of horizon T: kind 'loss' or 'gradient'."""
    if not _OPEN:
        return
    amount = batch_size(keys) * float(T) * int(points)
    for count in (c for c in _OPEN if c.thread == threading.get_ident()):
        if kind == "gradient":
            count.gradient_seconds += amount
        else:
            count.loss_seconds += amount


def rank_key(aux) -> tuple[np.ndarray, np.ndarray]:
    """(rollouts diverged, loss) of each point of an evaluation's aux, a non-finite loss as +inf:
    points order by the first, then the second."""
    loss = np.asarray(aux["loss"], dtype=np.float64)
    return np.asarray(aux["diverged"], dtype=np.int64), np.where(np.isfinite(loss), loss, np.inf)


def order(diverged, loss) -> np.ndarray:
    """Indices from the best point to the worst: fewest diverged, then lowest loss (stable)."""
    return np.lexsort((np.asarray(loss), np.asarray(diverged)))


def bounded_losses(aux) -> np.ndarray:
    """The loss of each point none of whose rollouts diverged, +inf for the others: the same
    order, restricted to the points a multi-start search may choose."""
    diverged, loss = rank_key(aux)
    return np.where(diverged == 0, loss, np.inf)
