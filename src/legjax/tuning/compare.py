"""Is the gradient worth it? One job of the optimizer study (`tuning/compare_optimizers.py`): the
gradient tuner against CMA-ES and random search on one scheme and optimizer seed, on the same
loss, bounds and training rollouts, each until it has spent the gradient run's rollouts and
seconds, and every answer evaluated on the tuner's held-out seeds (docs/tuning.md, "Is the
gradient worth it?").
"""

import math
import time

import numpy as np

from legjax.checks import InputError

# /2: CMA-ES draws from its own stream (derivative_free.optimizer_key); runs of /1 are not reused.
FORMAT = "legjax-compare/3"  # /3: ledgers counted where the loss is evaluated (legjax.tuning.ledger)


METHODS = ("gradient", "cma-es", "cma-es-box", "random")


LABELS = {"gradient": "gradient (legjax.tune)", "cma-es": "CMA-ES (evosax), σ₀ half a decade", "cma-es-box": "CMA-ES, unit box, σ₀ = 0.2",
          "random": "random search"}  # fmt: skip


POPULATION = 16  # points per vmapped call of CMA-ES and random search


HELD_OUT_CHUNK = 16  # points per held-out call (one compiled shape)


def _options(scheme: str, seed: int, quick: bool):
    from legjax.tuning import TuneOptions

    if quick:  # the same pipeline on a few seconds of simulated time
        return TuneOptions.recommended(scheme, search_seed=seed, T=3.0, short_T=1.0, steps=6, short_steps=2, batch=2, test=4,
                                       starts=8, keep=2, population_steps=2, conditions=False)  # fmt: skip
    return TuneOptions.recommended(scheme, search_seed=seed, conditions=False)


def _reference_phi(tuner):
    """The point whose ISEs scale the loss where the start diverges on every full-horizon training
    rollout (None otherwise: the start's own): the seed-0 population member with the median ISE θ1
    among those that keep every rollout bounded."""
    import jax.numpy as jnp

    from legjax.tuning.population import sample_starts

    if not tuner._start_diverges(1):
        return None
    o = tuner.options
    phis = sample_starts(tuner.space, np.asarray(tuner.space.encode(tuner.params.gains)), max(o.starts, 2), o.spread, 0)
    aux = tuner.objective(1).losses(jnp.asarray(phis))
    ok = np.flatnonzero(np.asarray(aux["diverged"]) == 0)
    if not len(ok):
        raise InputError(f"no member of the {len(phis)}-point reference population keeps every training rollout bounded")
    ise = np.asarray(aux["ise_theta1"])[ok]
    return phis[ok[np.argsort(ise, kind="stable")[(len(ok) - 1) // 2]]]


def _tuner(options, reference):
    from legjax.tuning import Tuner

    tuner = Tuner(options)
    if reference is not None:
        tuner.normalise_by(reference)
    return tuner


_WARM: set = set()  # (scheme, gradient) pairs this process has compiled


def _warm_up(options, reference, progress, gradient: bool = True) -> float:
    """Compile every program the timed runs use (once per process and scheme): a two-step gradient
    run with the same shapes, the population loss, evosax's ask and tell, and the held-out loss."""
    import dataclasses

    from legjax.tuning.derivative_free import Budget, cma_es, gradient_search

    if (options.scheme, gradient) in _WARM or (options.scheme, True) in _WARM:
        return 0.0
    t0 = time.perf_counter()
    small = dataclasses.replace(options, steps=2 if options.short_steps else 1, short_steps=1 if options.short_steps else 0,
                                population_steps=1, patience=1)  # fmt: skip
    tuner = _tuner(small, reference)
    if gradient:
        gradient_search(tuner, 1.0, reference_phi=reference)
    objective = tuner.objective(1)
    import jax.numpy as jnp

    phi0 = np.asarray(tuner.space.encode(tuner.params.gains))
    objective.losses(jnp.asarray(np.tile(phi0, (POPULATION, 1))))
    objective.losses(jnp.asarray(phi0[None]))
    for scaling in ("around", "box"):  # evosax's ask and tell, for the states of the first iterations too
        cma_es(objective, phi0, Budget(math.inf, max_iterations=3), T_full=options.T, population=POPULATION, scaling=scaling)
    _held_out_objective(tuner, reference).losses(jnp.asarray(np.tile(phi0, (HELD_OUT_CHUNK, 1))))
    _WARM.add((options.scheme, gradient))
    progress(f"{options.scheme}: compiled in {time.perf_counter() - t0:.0f} s")
    return time.perf_counter() - t0


def _held_out_objective(tuner, reference):
    """The training loss's form on the held-out seeds, scaled by the reference point's (or the
    start's) held-out ISEs, as the tuner's held-out table scales it."""
    import jax
    import jax.numpy as jnp

    from legjax.tuning.objective import batch_metrics_jit, make_objective, normalisers_of

    keys = jnp.stack([jax.random.PRNGKey(s) for s in tuner.options.test_seeds])
    params = tuner.params
    if reference is not None:
        params = params._replace(gains=tuner.space.decode(jnp.asarray(reference), params.gains))
    norm = normalisers_of(batch_metrics_jit(tuner.config, params, keys))
    return make_objective(tuner.config, tuner.params, tuner.space, keys, tuner.weights, norm)


def _held_out(objective, phis: list[np.ndarray]) -> list[dict]:
    import jax.numpy as jnp

    out = []
    for i in range(0, len(phis), HELD_OUT_CHUNK):
        chunk = phis[i : i + HELD_OUT_CHUNK]
        padded = np.stack(chunk + [chunk[-1]] * (HELD_OUT_CHUNK - len(chunk)))
        aux = objective.losses(jnp.asarray(padded))
        for j in range(len(chunk)):
            loss = float(aux["loss"][j])
            out.append({"loss": loss if math.isfinite(loss) else None, "ise_theta1": float(aux["ise_theta1"][j]) if math.isfinite(loss) else None,
                        "diverged": int(aux["diverged"][j])})  # fmt: skip
    return out


def run_job(scheme: str, seed: int, quick: bool, progress=print, budget_factor: float = 1.0, previous: dict | None = None) -> dict:
    """One scheme and optimizer seed: each method's trace and held-out values. With `previous` (an
    earlier result of this job), only the methods it lacks run, on its gradient run's budget."""
    from legjax.tuning.derivative_free import Budget, cma_es, gradient_search, measure_gradient_cost, random_search

    options = _options(scheme, seed, quick)
    reference = _reference_phi(_tuner(options, None))
    done = dict(previous["methods"]) if previous else {}
    compile_s = _warm_up(options, reference, progress, gradient="gradient" not in done)
    tuner = _tuner(options, reference)
    phi0 = np.asarray(tuner.space.encode(tuner.params.gains))
    traces = {}
    if "gradient" in done:
        cost = previous["gradient_cost"]
        end = done["gradient"]["entries"][-1]
        budget = Budget(budget_factor * end["rollouts"], budget_factor * end["seconds"])
    else:
        # measured on a tuner of its own: the search's tuner must evaluate its start inside its count
        cost = measure_gradient_cost(_tuner(options, reference).objective(1), phi0, repeats=2 if quick else 5)
        progress(f"{scheme} seed {seed}: a gradient costs {cost['ratio']:.2f} losses ({cost['gradient_s']:.3f} s against {cost['loss_s']:.3f} s)")
        traces["gradient"] = gradient_search(tuner, cost["ratio"], reference_phi=reference)
        g = traces["gradient"].final
        progress(f"{scheme} seed {seed}: gradient done, {g.rollouts:.0f} rollouts in {g.seconds:.1f} s")
        budget = Budget(budget_factor * g.rollouts, budget_factor * g.seconds)
    objective = _tuner(options, reference).objective(1)
    searches = {
        "cma-es": lambda: cma_es(objective, phi0, budget, T_full=options.T, population=POPULATION, scaling="around", seed=seed),
        "cma-es-box": lambda: cma_es(objective, phi0, budget, T_full=options.T, population=POPULATION, scaling="box", seed=seed),
        "random": lambda: random_search(objective, phi0, budget, T_full=options.T, population=POPULATION, seed=seed),
    }  # fmt: skip
    for name, search in searches.items():
        if name not in done:
            traces[name] = search()
    held = _held_out_objective(tuner, reference)
    result = {"format": FORMAT, "scheme": scheme, "seed": seed, "quick": quick, "budget_factor": budget_factor, "labels": tuner.space.labels,
              "gradient_cost": cost, "compile_s": compile_s if previous is None else previous["compile_s"],
              "reference_phi": None if reference is None else reference.tolist(),
              "train_seeds": options.train_seeds, "test_seeds": options.test_seeds, "methods": done}  # fmt: skip
    for name, trace in traces.items():
        answers, index = [], []
        for e in trace.entries:  # held-out values of each distinct answer
            if not answers or not np.array_equal(answers[-1], e.phi):
                answers.append(np.asarray(e.phi))
            index.append(len(answers) - 1)
        values = _held_out(held, answers)
        result["methods"][name] = {
            "entries": [
                {"rollouts": e.rollouts, "seconds": e.seconds, "score": e.score if math.isfinite(e.score) else None, "diverged": e.diverged,
                 "answer": i}
                for e, i in zip(trace.entries, index)
            ],
            "answers": [{"phi": a.tolist(), **v} for a, v in zip(answers, values)],
            "final_gains": tuner.space.describe(answers[-1]),
        }
        f = values[-1]
        progress(f"{scheme} seed {seed}: {name}: {trace.final.rollouts:.0f} rollouts, {trace.final.seconds:.1f} s, held-out loss "
                 f"{f['loss']}, ISE θ1 {f['ise_theta1']}, diverged {f['diverged']}")  # fmt: skip
    result["methods"] = {name: result["methods"][name] for name in METHODS if name in result["methods"]}
    return result
