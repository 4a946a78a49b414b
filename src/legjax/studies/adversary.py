"""The worst scenario a controller faces, found by gradient (MODEL.md §9, docs/tuning.md).

Projected gradient ascent on a scenario's continuous knobs (`scenarios.ADVERSARY_KNOBS`: the true
plant's factors, the true delay, the encoder bias, the load step) inside the family's box, from
the worst of the sampled scenarios, the other knobs (initial state, reference, disturbance draws,
noise) kept. The knobs move in box coordinates u ∈ [0, 1]^d with normalised steps
u ← clip(u + η·g/max|g|, 0, 1) (the knobs' scales differ by four orders of magnitude), the
gradient g of the objective by forward mode (d = 10 tangents). The result is the worst point seen,
the starts included, so it is at least as bad as the worst sampled scenario; a step that makes
the rollout diverge ends that start's ascent with the diverged scenario as its result.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from legjax.ahead import precompilable
from legjax.metrics import rollout_metrics
from legjax.scenarios import ADVERSARY_KNOBS, Family, Knobs, knob_box, settle_time


def _box(fam: Family):
    lows, highs, sizes = [], [], []
    for name in ADVERSARY_KNOBS:
        lo, hi = knob_box(fam, name)
        lows.append(np.atleast_1d(lo))
        highs.append(np.atleast_1d(hi))
        sizes.append(np.atleast_1d(lo).size)
    return np.concatenate(lows), np.concatenate(highs), sizes


def _with(knobs: Knobs, values: jax.Array, sizes, template: Knobs) -> Knobs:
    out, i = {}, 0
    for name, size in zip(ADVERSARY_KNOBS, sizes):
        out[name] = values[i : i + size].reshape(jnp.shape(getattr(template, name)))
        i += size
    return knobs._replace(**out)


def _objective(config, metric: str, t_settle: float, sizes: tuple, params, lo, span, u, key, kn):
    """(metric, diverged) of the scenario kn with the adversary's knobs at box coordinates u."""
    from legjax.scenarios import apply

    m = rollout_metrics(config, apply(params, _with(kn, lo + span * u, sizes, kn)), key, t_settle=t_settle)
    return m[metric], m["diverged"]


_STATIC = (0, 1, 2, 3)
_value = precompilable(jax.jit(_objective, static_argnums=_STATIC), static_argnums=_STATIC)
_gradient = precompilable(jax.jit(jax.jacfwd(_objective, argnums=7, has_aux=True), static_argnums=_STATIC), static_argnums=_STATIC)


def _arguments(config, fam: Family, knobs: Knobs, metric: str):
    """The static arguments and the box (lo, span) of the adversary's programs. Its gradient is
    forward mode, which runs the transpose delay line (`Config.delay_adjoint` is reverse mode's)."""
    config = dataclasses.replace(config, delay_adjoint="transpose")
    lo, hi, sizes = _box(fam)
    dtype = np.asarray(knobs.theta1_0).dtype
    lo, hi = jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)
    span = jnp.where(hi > lo, hi - lo, 1.0)
    return (config, metric, settle_time(config.T), tuple(sizes)), lo, span


def programs(config, params, fam: Family, keys, knobs: Knobs, metric: str = "ise_theta1_settled") -> list[tuple]:
    """(function, *arguments) of the programs `worst_case` compiles, for `legjax.ahead`."""
    static, lo, span = _arguments(config, fam, knobs, metric)
    kn = jax.tree_util.tree_map(lambda v: v[0], knobs)
    u = jnp.zeros(lo.shape, lo.dtype)
    return [(fn, *static, params, lo, span, u, keys[0], kn) for fn in (_value, _gradient)]


def worst_case(config, params, fam: Family, keys, knobs: Knobs, scores: np.ndarray, *, starts: int = 3, steps: int = 8,
               step_size: float = 0.25, metric: str = "ise_theta1_settled", progress=None) -> dict:
    """The worst scenario found from the `starts` highest-scoring sampled scenarios (scores: the
    metric of each, NaN or inf for a diverged one, which is already a worst case and returned as such).
    Returns {"metric", "value", "diverged", "knobs", "start_index", "start_value", "path"}."""
    from legjax.scenarios import knobs_to_json

    static, lo, span = _arguments(config, fam, knobs, metric)
    sizes = static[3]
    scores = np.asarray(scores, dtype=np.float64)

    def grad_fn(u, key, kn):
        return _gradient(*static, params, lo, span, u, key, kn)

    def value_fn(u, key, kn):
        return _value(*static, params, lo, span, u, key, kn)

    order = np.argsort(np.where(np.isfinite(scores), scores, np.inf))[::-1]
    best = None
    for rank, index in enumerate(order[:starts]):
        kn = jax.tree_util.tree_map(lambda v: v[index], knobs)
        key = keys[index]
        u = jnp.clip((jnp.concatenate([jnp.atleast_1d(getattr(kn, n)).ravel() for n in ADVERSARY_KNOBS]) - lo) / span, 0.0, 1.0)
        value, diverged = value_fn(u, key, kn)
        path = [float(value)]
        record = (float(value), bool(diverged), u)
        for _ in range(steps if not bool(diverged) else 0):
            g, _ = grad_fn(u, key, kn)
            scale = jnp.max(jnp.abs(g))
            if not bool(jnp.isfinite(scale)) or float(scale) == 0.0:
                break
            u = jnp.clip(u + step_size * g / scale, 0.0, 1.0)
            value, diverged = value_fn(u, key, kn)
            path.append(float(value))
            if bool(diverged):
                record = (float(value), True, u)
                break
            if float(value) > record[0]:
                record = (float(value), False, u)
        if progress:
            progress(f"adversary: start {rank + 1}/{starts} (sampled scenario {int(index)}): {metric} {path[0]:.4g} → "
                     f"{'diverged' if record[1] else f'{record[0]:.4g}'}")  # fmt: skip
        candidate = {"metric": metric, "value": record[0], "diverged": record[1], "start_index": int(index), "start_value": path[0],
                     "path": path, "knobs": knobs_to_json(_with(kn, lo + span * record[2], sizes, kn))}  # fmt: skip
        if best is None or (candidate["diverged"], candidate["value"]) > (best["diverged"], best["value"]):
            best = candidate
    return best
