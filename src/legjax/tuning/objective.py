"""The tuning loss and its exact gradient.

    L(φ) = mean (or CVaR_α) over the training rollouts that did not diverge of
           w_θ · ISE_θ1 / ISE_θ1⁰ + w_f · ISE_f / ISE_f⁰ + w_τ · P_τ + w_s · ISE_θ1,s / ISE_θ1,s⁰,
    P_τ  = Σ_k Σ_j max(|τ_cmd,j(t_k)| − τ_max, 0)² / τ_max² · dt,

where ISE_f is weighted by a smooth version of the regular set (MODEL.md §3), ⁰ marks the training batch's mean under the
starting gains (Table 2, or a point of the search where Table 2 diverges on every rollout), and P_τ is a smooth (C¹) penalty on the commanded torque beyond the motor limit (the
clip itself has zero gradient once saturated), and ISE_θ1,s is the settled window's ISE, over
t ≥ t_s = min(10 s, T/2) (MODEL.md §9: whole-run ISE is mostly the start-up). φ are the log-gains of
the tuning space. The training rollouts are PRNG keys, a PlantBatch (mismatched plants) or a
ScenarioBatch (MODEL.md §9 scenarios, `legjax.scenarios`).
"""

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from legjax.ahead import precompilable
from legjax.checks import InputError, one_of
from legjax.config import DELAY_ADJOINTS, Config, Params
from legjax.metrics import rollout_metrics
from legjax.scan import default_checkpoint
from legjax.tuning import ledger
from legjax.tuning.space import TuningSpace

GRADIENT_MODES = ("reverse", "forward")


class Robust(NamedTuple):
    """The loss's robustness term (issue 26): weight · Σ_d max(M_s(d) − max_ms, 0)², where M_s(d)
    is the peak sensitivity |1/(1 + L)| of the loop broken at the outer measurement
    (`legjax.linear.robust.sensitivity_peaks`), linearised about θ1d = theta1 with the nominal
    plant, the true sensor delay d (each of true_delays; the predictor keeps its D') and the
    frequency response on `points` log-spaced frequencies from omega_min to omega_max (rad/s).
    Smooth (C¹) in every gain; zero wherever the bound holds."""

    max_ms: float
    true_delays: tuple[float, ...]
    weight: float = 10.0
    theta1: float = 0.5
    omega_min: float = 1e-3
    omega_max: float = 200.0
    points: int = 800

    def omega(self) -> np.ndarray:
        return np.geomspace(self.omega_min, self.omega_max, self.points)


class Weights(NamedTuple):
    theta: float = 1.0
    force: float = 1.0
    torque: float = 1.0
    settled: float = 0.0  # w_s, the settled window's ISE θ1
    peak: float = 0.0  # w_p, the commanded torque's peak beyond the limit (`peak_excess`)
    robust: Robust | None = None  # the robustness term (None: none)


class Normalisers(NamedTuple):
    ise_theta1: jax.Array
    ise_f: jax.Array
    ise_theta1_settled: jax.Array | float = 1.0


class ScenarioBatch(NamedTuple):
    """Training rollouts that each run a scenario of their own (`legjax.scenarios`): keys (B, 2)
    and the scenarios' Knobs, each with a leading axis B."""

    keys: jax.Array
    knobs: object


class PlantBatch(NamedTuple):
    """Training rollouts that each run a true plant of their own (the controllers keep the nominal
    one): disturbance keys (B, 2), true inertial parameters p (B, 5) and, optionally, true sensor
    delays (B,) (the predictor keeps its own D'^s)."""

    keys: jax.Array
    p: jax.Array
    sensor_delay: jax.Array | None = None


def batch_metrics(config: Config, params: Params, keys, checkpoint: int | None = None) -> dict[str, jax.Array]:
    """Metrics of MODEL.md §7 plus the torque penalty, for each key (vmapped; no trajectory is kept).
    `keys` is an array of PRNG keys (the nominal plant), a PlantBatch or a ScenarioBatch."""
    from legjax.scenarios import settle_time

    t_settle = settle_time(config.T)
    if isinstance(keys, ScenarioBatch):
        from legjax.scenarios import apply

        def scenario(key, knobs):
            return rollout_metrics(config, apply(params, knobs), key, checkpoint=checkpoint, t_settle=t_settle)

        return jax.vmap(scenario)(keys.keys, keys.knobs)
    if isinstance(keys, PlantBatch):
        def one(key, p, delay):
            true = params._replace(plant=params.plant._replace(p=p))
            if delay is not None:
                true = true._replace(sensor_delay=delay)
            return rollout_metrics(config, true, key, checkpoint=checkpoint, t_settle=t_settle)

        if keys.sensor_delay is None:
            return jax.vmap(lambda key, p: one(key, p, None))(keys.keys, keys.p)
        return jax.vmap(one)(keys.keys, keys.p, keys.sensor_delay)
    return jax.vmap(lambda key: rollout_metrics(config, params, key, checkpoint=checkpoint, t_settle=t_settle))(keys)


# Compiled once per (Config, checkpoint) and batch shape, whatever the gains, keys or tuner instance.
batch_metrics_jit = precompilable(jax.jit(batch_metrics, static_argnums=(0, 3)), static_argnums=(0, 3))


def start_metrics(config: Config, params: Params, keys) -> dict[str, jax.Array]:
    """`batch_metrics_jit` of a point a tuner scores its loss by (the start, the normalising
    point), counted as one loss evaluation (`legjax.tuning.ledger`)."""
    ledger.add("loss", config.T, keys)
    return batch_metrics_jit(config, params, keys)

EVALUATION_CHUNK = 64  # rollouts per call of `chunked_batch_metrics`: the corner set's size


def chunked_batch_metrics(config: Config, params: Params, keys, chunk: int = EVALUATION_CHUNK) -> dict[str, jax.Array]:
    """`batch_metrics_jit` over a batch in calls of `chunk` rollouts (the last one padded with
    copies of the final rollout, dropped again), so that batches of any size share one compiled
    program per Config: the evaluation's 256 held-out scenarios and 64 corners compile once, not
    twice (docs/performance.md). Each rollout's metrics are those of the whole-batch call."""
    n = jax.tree_util.tree_leaves(keys)[0].shape[0]
    if n <= chunk:
        return batch_metrics_jit(config, params, keys)
    pad = -n % chunk
    padded = jax.tree_util.tree_map(lambda v: jnp.concatenate([v, jnp.repeat(v[-1:], pad, axis=0)]) if pad else v, keys)
    parts = [batch_metrics_jit(config, params, jax.tree_util.tree_map(lambda v: v[i : i + chunk], padded)) for i in range(0, n + pad, chunk)]
    return jax.tree_util.tree_map(lambda *vs: jnp.concatenate(vs)[:n], *parts)


def normalisers_of(m: dict) -> Normalisers:
    """The batch's mean ISEs from its metrics (under the Table 2 baseline), over the rollouts that
    did not diverge (all of them if every one did: their frozen ISEs are still finite)."""
    floor = 1e-12  # a baseline that is exactly zero would make the ratio meaningless
    ok = ~m["diverged"]
    ok = jnp.where(jnp.any(ok), ok, True)

    def mean(v):
        return jnp.sum(jnp.where(ok, v, 0.0)) / jnp.sum(ok.astype(v.dtype))

    return Normalisers(jnp.maximum(mean(m["ise_theta1"]), floor), jnp.maximum(mean(m["ise_f_smooth"]), floor),
                       jnp.maximum(mean(m["ise_theta1_settled"]), floor))  # fmt: skip


def normalisers(config: Config, params: Params, keys: jax.Array) -> Normalisers:
    """The training batch's mean ISEs under `params` (the Table 2 baseline)."""
    return normalisers_of(batch_metrics_jit(config, params, keys))


def loss_from_metrics(m: dict, weights: Weights, norm: Normalisers, torque_limit=None) -> jax.Array:
    """Per-rollout loss from batch metrics (shape of the batch). The force term uses the smooth
    regular-set weight (`legjax.regular_set.regular_weight`), so the loss has no jump where a sample
    crosses |sin θ1| = s_min. The peak term (weights.peak > 0) needs the torque limit."""
    loss = (
        weights.theta * m["ise_theta1"] / norm.ise_theta1
        + weights.force * m["ise_f_smooth"] / norm.ise_f
        + weights.torque * m["torque_penalty"]
        + weights.settled * m["ise_theta1_settled"] / norm.ise_theta1_settled
    )
    if weights.peak:
        loss = loss + weights.peak * peak_excess(m, torque_limit)
    return loss


def peak_excess(m: dict, torque_limit) -> jax.Array:
    """Σ_j max(peak |τ_j| / τ_max − 1, 0)² per rollout: the commanded torque's largest excursion
    beyond the limit, where `torque_penalty` integrates the excess over time (a start-up spike of
    20 ms at 4× the limit costs it 0.18, this 9)."""
    if torque_limit is None:
        raise InputError("the loss's peak-torque term needs a torque limit (--saturation)")
    return sum(jnp.square(jnp.maximum(m[name] / torque_limit - 1.0, 0.0)) for name in ("peak_tau1", "peak_tau2"))


class Aggregate(NamedTuple):
    """How the per-rollout losses of a batch become one number: their mean, or CVaR_α, the mean of
    the worst ⌈α·B⌉ of the B rollouts (risk-averse; α = 1 is the mean)."""

    kind: str = "mean"
    alpha: float = 1.0

    @classmethod
    def parse(cls, text: str) -> "Aggregate":
        if text == "mean":
            return cls()
        kind, _, alpha = text.partition(":")
        try:
            value = float(alpha)
        except ValueError:
            value = math.nan
        if kind != "cvar" or not 0.0 < value <= 1.0:
            raise InputError(f"aggregate {text!r} must be 'mean' or 'cvar:α' with 0 < α ≤ 1")
        return cls("cvar", value)

    def __str__(self) -> str:
        return "mean" if self.kind == "mean" else f"cvar:{self.alpha:g}"


MEAN = Aggregate()


def aggregate_losses(losses: jax.Array, diverged: jax.Array, aggregate: Aggregate = MEAN) -> jax.Array:
    """One loss for a batch of per-rollout losses. Diverged rollouts are left out (their frozen
    state gives a finite loss with a meaningless gradient); if every rollout diverged the loss is
    +inf, which the tuner rejects. The tuner's step rejection keeps divergence from being free."""
    ok = ~diverged
    n_ok = jnp.sum(ok.astype(losses.dtype))
    if aggregate.kind == "mean":
        value = jnp.sum(jnp.where(ok, losses, 0.0)) / jnp.maximum(n_ok, 1.0)
    else:
        k = max(1, math.ceil(aggregate.alpha * losses.shape[0]))
        worst, index = jax.lax.top_k(jnp.where(ok, losses, -jnp.inf), k)
        picked = ok[index]
        value = jnp.sum(jnp.where(picked, worst, 0.0)) / jnp.maximum(jnp.sum(picked.astype(losses.dtype)), 1.0)
    return jnp.where(n_ok > 0, value, jnp.inf)


def robust_penalty(config: Config, params: Params, robust: Robust) -> tuple[jax.Array, jax.Array]:
    """(the robustness term of `robust`, M_s at each of its true delays) for `params`' gains."""
    from legjax.linear.robust import sensitivity_peaks

    peaks = sensitivity_peaks(config, params, robust.true_delays, robust.omega(), theta1=robust.theta1)
    excess = jnp.maximum(peaks - robust.max_ms, 0.0)
    return robust.weight * jnp.sum(excess * excess), peaks


def _loss(config: Config, space: TuningSpace, weights: Weights, aggregate: Aggregate, checkpoint, params: Params, keys, norm, phi):
    tuned = params._replace(gains=space.decode(phi, params.gains))
    m = batch_metrics(config, tuned, keys, checkpoint)
    value = aggregate_losses(loss_from_metrics(m, weights, norm, tuned.torque_limit), m["diverged"], aggregate)
    robust = {}
    if weights.robust is not None:  # the nominal loop's margins, added to the batch's loss
        penalty, peaks = robust_penalty(config, tuned, weights.robust)
        value = value + penalty
        robust = {"robust_penalty": penalty, "ms": jnp.max(peaks)}
    ok = ~m["diverged"]

    def mean(v):
        return jnp.sum(jnp.where(ok, v, 0.0)) / jnp.maximum(jnp.sum(ok.astype(v.dtype)), 1.0)

    aux = {
        "loss": value,
        "ise_theta1": mean(m["ise_theta1"]),
        "ise_f": mean(m["ise_f"]),
        "ise_f_smooth": mean(m["ise_f_smooth"]),
        "torque_penalty": mean(m["torque_penalty"]),
        "ise_theta1_settled": mean(m["ise_theta1_settled"]),
        "diverged": jnp.sum(m["diverged"].astype(jnp.int32)),
        "diverged_mask": m["diverged"],
        **robust,
    }
    return value, aux


@precompilable(static_argnums=(0, 1, 2, 3, 4))
def _evaluate(config: Config, space: TuningSpace, weights: Weights, aggregate: Aggregate, mode: str, params: Params, keys, norm, phi):
    if mode == "reverse":
        checkpoint = default_checkpoint(config)
        (_, aux), g = jax.value_and_grad(lambda p: _loss(config, space, weights, aggregate, checkpoint, params, keys, norm, p), has_aux=True)(phi)
        return g, aux
    return jax.jacfwd(lambda p: _loss(config, space, weights, aggregate, None, params, keys, norm, p), has_aux=True)(phi)


@precompilable(static_argnums=(0, 1, 2, 3))
def _population_losses(config: Config, space: TuningSpace, weights: Weights, aggregate: Aggregate, params: Params, keys, norm, phis):
    return jax.vmap(lambda phi: _loss(config, space, weights, aggregate, None, params, keys, norm, phi)[1])(phis)


class Objective(NamedTuple):
    """φ ↦ (gradient, aux) of the tuning loss; one compiled program per (Config, space, weights,
    aggregate, mode, delay adjoint) and batch shape, shared by every tuner that asks for it (params,
    keys and normalisers are traced arguments). `losses` scores a population of points φ (P, n) in
    one vmapped call; a population's gradients are this one-point program's, member by member
    (`population._refine`).

    delay_adjoint: how reverse mode differentiates the LADRC schemes' delay lines
    (`Config.delay_adjoint`, `legjax.delay`): 'history' (the default), the read's cotangents in
    reverse time, or 'transpose', JAX's own, which copies each line's cotangent buffer twice per
    backward step (2.6× against 6.8× the loss for sp at T = 30 s, docs/performance.md). The two
    agree to rounding. Forward mode always runs the transpose line (a custom VJP has no forward
    mode); `config` keeps what it was given, and the losses without gradients run it."""

    config: Config
    space: TuningSpace
    weights: Weights
    aggregate: Aggregate
    mode: str
    params: Params
    keys: jax.Array
    norm: Normalisers
    delay_adjoint: str = "history"

    @property
    def gradient_config(self) -> Config:
        """The Config the gradient programs run: `config` with reverse mode's delay adjoint, or
        the transpose line in forward mode."""
        adjoint = self.delay_adjoint if self.mode == "reverse" else "transpose"
        return dataclasses.replace(self.config, delay_adjoint=adjoint)

    def __call__(self, phi):
        ledger.add("gradient", self.config.T, self.keys)
        return _evaluate(self.gradient_config, self.space, self.weights, self.aggregate, self.mode, self.params, self.keys, self.norm, phi)

    def losses(self, phis):
        """aux (loss, ISEs, diverged) of each row of phis, without gradients."""
        ledger.add("loss", self.config.T, self.keys, phis.shape[0])
        return _population_losses(self.config, self.space, self.weights, self.aggregate, self.params, self.keys, self.norm, phis)

    def programs(self, phi, starts: int | None = None) -> list[tuple]:
        """(function, *arguments) of the programs this objective compiles, for `legjax.ahead`: with
        `starts`, a population search's scoring of its starting points, then the gradient (which
        the search's refinement and the descent share). phi stands in for a point by its type."""
        static = (self.config, self.space, self.weights, self.aggregate)
        gradient = (self.gradient_config, *static[1:], self.mode)
        dynamic = (self.params, self.keys, self.norm)
        out = []
        if starts is not None:
            out.append((_population_losses, *static, *dynamic, jnp.zeros((starts,) + phi.shape, phi.dtype)))
        return out + [(_evaluate, *gradient, *dynamic, phi)]


def make_objective(config: Config, params: Params, space: TuningSpace, keys: jax.Array, weights: Weights, norm: Normalisers,
                   mode: str = "forward", aggregate: Aggregate = MEAN, delay_adjoint: str = "history") -> Objective:
    """φ ↦ (gradient, aux) with the gradient by reverse (checkpointed) or forward mode; jitted.
    delay_adjoint: reverse mode's for the delay lines (Objective)."""
    if mode not in GRADIENT_MODES:
        raise InputError(f"gradient mode {mode!r} is not one of {list(GRADIENT_MODES)}")
    one_of("delay_adjoint", delay_adjoint, DELAY_ADJOINTS)
    return Objective(config, space, Weights(*weights), aggregate, mode, params, keys, norm, delay_adjoint)
