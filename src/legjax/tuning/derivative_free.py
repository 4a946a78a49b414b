"""Derivative-free search on the tuning loss, and one budget ledger for it and the gradient tuner.

What a control engineer would otherwise use to tune the gains, measured on the same loss, bounds
and training rollouts as `legjax.tuning.Tuner` (docs/tuning.md, "Is the gradient worth it?"):

- random search: points drawn in the bounds, log-uniform for the log-space gains, uniform for
  the linear ones (ẑ(0), k_ff, k_pv); the floor any method must beat;
- CMA-ES (evosax, the `[compare]` extra): a Gaussian search distribution adapted from ranks,
  with its mean at the tuner's start, its step σ₀ half a decade on each log-space gain (the
  spread of the tuner's multi-start draw), or 0.2 of each range with the bounds mapped onto the
  unit cube.

Both evaluate a population of points per call, vmapped (`Objective.losses`), and rank points by
(rollouts diverged, loss), the rule the gradient tuner ranks its best point by
(`legjax.tuning.ledger`). A candidate outside the bounds is evaluated at its projection onto
them, with the squared distance added to its loss for the search's ranking.

Budgets count rollouts and seconds. Rollouts are counted where the loss is evaluated
(`ledger.counting`): a loss of one point on B rollouts of horizon T costs B·T/T_full rollouts, a
gradient `gradient_cost` times that (a measured ratio, `measure_gradient_cost`). Seconds are wall
time of the search itself, once compiled.
"""

import contextlib
import functools
import math
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from legjax.checks import InputError
from legjax.tuning.ledger import batch_size, counting, order, rank_key
from legjax.tuning.space import TuningSpace


class Budget(NamedTuple):
    """Stop once both counts are spent: at least `rollouts` rollout-equivalents and `seconds` of wall time."""

    rollouts: float
    seconds: float = 0.0
    max_iterations: int = 100_000

    def spent(self, rollouts: float, seconds: float, iterations: int) -> bool:
        return (rollouts >= self.rollouts and seconds >= self.seconds) or iterations >= self.max_iterations


class Entry(NamedTuple):
    """The search after one iteration: what it has spent and the point it would answer with."""

    rollouts: float
    seconds: float
    phi: np.ndarray  # the answer: best point so far by (diverged, loss)
    score: float  # its training loss (+inf if none was finite)
    diverged: int = 0  # its training rollouts that diverged


class Trace(NamedTuple):
    """A method's spending and answers: entries[0] is its start (scored, but the gradient's), then
    one entry per iteration. (The study reads an answer at a budget off its JSON:
    `compare_report.value_at`.)"""

    method: str
    seed: int
    entries: list[Entry]

    @property
    def final(self) -> Entry:
        return self.entries[-1]


def rollout_cost(objective, T_full: float) -> float:
    """Rollout-equivalents of one loss evaluation of one point: B · T / T_full."""
    return batch_size(objective.keys) * objective.config.T / T_full


class Scaling(NamedTuple):
    """The coordinates a derivative-free search moves in: x = (φ − offset)/scale, per tunable, and
    the bounds in x. `unit_box`: the bounds mapped onto [0, 1]ⁿ. `around`: x = 0 at a point, one
    unit a decade of each log-space gain, and one unit of each linear one (k_ff, k_pv, ẑ(0))."""

    offset: np.ndarray
    scale: np.ndarray
    lower: np.ndarray  # bounds in x
    upper: np.ndarray

    @classmethod
    def unit_box(cls, space: TuningSpace) -> "Scaling":
        lo, hi = (np.asarray(b, dtype=np.float64) for b in (space.lower(), space.upper()))
        return cls(lo, hi - lo, np.zeros_like(lo), np.ones_like(lo))

    @classmethod
    def around(cls, space: TuningSpace, phi0) -> "Scaling":
        phi0 = np.asarray(phi0, dtype=np.float64)
        scale = np.asarray([math.log(10.0) if t.log else 1.0 for t in space.tunables])
        lo, hi = (np.asarray(b, dtype=np.float64) for b in (space.lower(), space.upper()))
        return cls(phi0, scale, (lo - phi0) / scale, (hi - phi0) / scale)

    def to_x(self, phi):
        return (phi - self.offset) / self.scale

    def to_phi(self, x):
        return self.offset + x * self.scale

    def clip(self, x):
        return np.clip(x, self.lower, self.upper)


def _evaluate(objective, phis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return rank_key(objective.losses(jnp.asarray(phis)))


def _search(method: str, objective, phi0, budget: Budget, T_full: float, seed: int, box: Scaling,
            propose: Callable[[int], np.ndarray], learn: Callable[[np.ndarray, np.ndarray], None] | None,
            progress: Callable[[str], None] | None) -> Trace:
    """The loop both searches share: propose raw points x, score their projections onto the
    bounds, tell the search their ranks by (diverged, loss + the squared distance projected), and
    keep the best by (diverged, loss)."""
    with counting() as count:
        t0 = time.perf_counter()
        best_phi = np.asarray(phi0, dtype=np.float64)
        diverged, loss = _evaluate(objective, best_phi[None])
        best = (int(diverged[0]), float(loss[0]))
        entries = [Entry(count.rollouts(T_full, 1.0), time.perf_counter() - t0, best_phi, best[1], best[0])]
        iteration = 0
        while not budget.spent(entries[-1].rollouts, time.perf_counter() - t0, iteration):
            x = propose(iteration)
            inside = box.clip(x)
            phis = box.to_phi(inside)
            diverged, loss = _evaluate(objective, phis)
            if learn is not None:  # CMA-ES ranks, so the order's positions are its fitness
                ranks = np.empty(len(phis))
                ranks[order(diverged, loss + np.sum((x - inside) ** 2, axis=1))] = np.arange(len(phis))
                learn(x, ranks)
            i = int(order(diverged, loss)[0])
            if (int(diverged[i]), float(loss[i])) < best:
                best, best_phi = (int(diverged[i]), float(loss[i])), phis[i]
            iteration += 1
            entries.append(Entry(count.rollouts(T_full, 1.0), time.perf_counter() - t0, best_phi, best[1], best[0]))
            if progress and iteration % 10 == 0:
                progress(f"{method} seed {seed}: iteration {iteration}, {entries[-1].rollouts:.0f} rollouts, {entries[-1].seconds:.0f} s, "
                         f"best {best[1]:.4g} ({best[0]} diverged)")  # fmt: skip
    return Trace(method, seed, entries)


def random_search(objective, phi0, budget: Budget, *, T_full: float, population: int = 16, seed: int = 0,
                  progress: Callable[[str], None] | None = None) -> Trace:
    """Points drawn uniformly in the unit box of the bounds (log-uniform for the log-space gains),
    `population` per vmapped call; the answer is the best point so far (the start included)."""
    rng = np.random.default_rng((seed, 0x4A4D))
    n = len(objective.space.tunables)
    box = Scaling.unit_box(objective.space)
    return _search("random", objective, phi0, budget, T_full, seed, box, lambda _: rng.uniform(0.0, 1.0, (population, n)), None, progress)


CMA_SCALINGS = {"around": 0.5, "box": 0.2}  # each scaling's default σ₀
STD_MIN = 1e-8  # the smallest step σ: finer than 1e-8 of a decade (or of a linear gain) tells the loss nothing


def cma_es(objective, phi0, budget: Budget, *, T_full: float, population: int = 16, scaling: str = "around",
           sigma: float | None = None, seed: int = 0, progress: Callable[[str], None] | None = None) -> Trace:
    """CMA-ES (evosax) with its mean at phi0 and step σ₀ in the coordinates of `scaling`:
    "around" (the default, σ₀ = 0.5: half a decade on each log-space gain, 0.5 on each linear
    one, as the gradient tuner's multi-start draw spreads) or "box" (the bounds mapped onto the
    unit cube, σ₀ = 0.2 of each range). The answer is the best point evaluated so far (the start
    included)."""
    if scaling not in CMA_SCALINGS:
        raise InputError(f"scaling {scaling!r} is not one of {list(CMA_SCALINGS)}")
    sigma = CMA_SCALINGS[scaling] if sigma is None else sigma
    try:
        from evosax.algorithms import CMA_ES
    except ImportError:
        raise InputError("CMA-ES needs evosax: pip install -e '.[compare]'") from None
    box = Scaling.around(objective.space, phi0) if scaling == "around" else Scaling.unit_box(objective.space)
    n = len(objective.space.tunables)
    with _evosax_numerics():
        es = _cma(CMA_ES, population, n)
        params = es.default_params.replace(std_init=jnp.asarray(sigma), std_min=STD_MIN)
        key, init = jax.random.split(optimizer_key(seed))
        state = es.init(init, jnp.asarray(box.to_x(np.asarray(phi0))), params)
    box_state = {"state": state, "key": key}

    def propose(_):
        with _evosax_numerics():
            box_state["key"], ask = jax.random.split(box_state["key"])
            x, box_state["state"] = es.ask(ask, box_state["state"], params)
        return np.asarray(x, dtype=np.float64)

    def learn(x, fitness):
        with _evosax_numerics():
            box_state["key"], tell = jax.random.split(box_state["key"])
            box_state["state"], _ = es.tell(tell, jnp.asarray(x), jnp.asarray(fitness), box_state["state"], params)

    return _search("cma-es" if scaling == "around" else "cma-es-box", objective, phi0, budget, T_full, seed, box, propose, learn, progress)


# CMA-ES draws from a stream of its own: PRNGKey(seed) is training rollout `seed`'s key, and
# under jax 0.10 split(k)[i] == fold_in(k, i), so splitting it would reuse that rollout's
# disturbance (stream 0) and plant (stream 1) keys.
OPTIMIZER_STREAM = 0x0C3A


def optimizer_key(seed: int) -> jax.Array:
    """The key CMA-ES with optimizer seed `seed` starts from: fold_in(PRNGKey(seed), OPTIMIZER_STREAM)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), OPTIMIZER_STREAM)


@contextlib.contextmanager
def _evosax_numerics():
    """evosax mixes Python and int32 scalars with floats and broadcasts (μ + σ·z): it needs JAX's
    standard promotion whatever the caller set (legjax's tests run with strict promotion)."""
    with jax.numpy_dtype_promotion("standard"), jax.numpy_rank_promotion("allow"):
        yield


@functools.cache
def _cma(cls, population: int, n: int):
    """One evosax instance per shape: its ask and tell are compiled per instance (`self` is static)."""
    return cls(population_size=population, solution=jnp.zeros(n))


def gradient_search(tuner, gradient_cost: float, *, reference_phi=None, progress: Callable[[str], None] | None = None) -> Trace:
    """The gradient tuner as `python -m legjax.tune` runs it (multi-start search, then its stages
    until the step limit or patience), with its spending counted. Its answer after each step is
    the best full-horizon point so far, or the current point before the full-horizon stage.

    Rollouts: counted as the tuner evaluates (`ledger.counting`), its start's and its normalising
    point's metrics and the multi-start search included: each loss of one point B·T/T_full, each
    gradient `gradient_cost` times that.
    `reference_phi`: the point whose ISEs scale the loss after the multi-start search, where
    the start diverges (`Tuner.normalise_by`), instead of the point the search chose."""
    o = tuner.options
    with counting() as count:
        t0 = time.perf_counter()
        state, opt_state = tuner.initial(progress)
        if reference_phi is not None:
            tuner.normalise_by(reference_phi, state)
        entries = [Entry(count.rollouts(o.T, gradient_cost), time.perf_counter() - t0, np.asarray(state.phi), math.inf)]
        while not tuner.done(state):
            state, opt_state, row = tuner.step(state, opt_state)
            answered = state.best_step >= 0
            phi = state.best_phi if answered else state.accepted_phi
            entries.append(Entry(count.rollouts(o.T, gradient_cost), time.perf_counter() - t0, np.asarray(phi),
                                 state.best_loss if answered else math.inf, state.best_diverged if answered else 0))  # fmt: skip
            if progress and state.step % 10 == 0:
                progress(f"gradient seed {o.population_seed}: step {state.step}, {entries[-1].rollouts:.0f} rollouts, "
                         f"{entries[-1].seconds:.0f} s, loss {row['loss']:.4g}")  # fmt: skip
    return Trace("gradient", o.population_seed, entries)


def measure_gradient_cost(objective, phi, repeats: int = 5) -> dict:
    """Seconds of one loss and of one gradient of `objective` at phi (medians after compiling,
    timed as `python -m legjax.bench` times), and their ratio: the rollout-equivalents of a
    gradient per rollout of a loss."""
    from legjax.profiling import median_time

    phi = jnp.asarray(phi)
    loss, gradient = (lambda: objective.losses(phi[None])["loss"]), (lambda: objective(phi)[0])
    jax.block_until_ready((loss(), gradient()))  # compiles
    loss_s, grad_s = median_time(loss, repeats), median_time(gradient, repeats)
    return {"loss_s": loss_s, "gradient_s": grad_s, "ratio": grad_s / loss_s}
