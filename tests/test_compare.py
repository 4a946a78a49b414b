"""The optimizer comparison (issue 12): each method improves on its start on a tiny problem, the
budget ledger counts what was run, and the report reads each method off at the paired budget."""

import itertools
import math

import jax
import numpy as np
import pytest

from legjax.tuning import TuneOptions, Tuner, ledger
from legjax.tuning import objective as objective_module
from legjax.tuning.derivative_free import Budget, Scaling, cma_es, gradient_search, random_search, rollout_cost
from legjax.tuning.ledger import order, rank_key


def _loss(aux) -> float:
    """The loss of a one-point evaluation, +inf where a rollout diverged."""
    diverged, loss = rank_key(aux)
    return float(loss[0]) if diverged[0] == 0 else math.inf


@pytest.fixture(scope="module")
def tiny():
    """smc on 1.5 s with two training rollouts: Table 2's K_f and Δ are far from the best here."""
    options = TuneOptions("smc", T=1.5, short_T=1.5, short_steps=0, steps=4, batch=2, test=2, lr=0.2, patience=10)
    tuner = Tuner(options)
    return tuner, np.asarray(tuner.space.encode(tuner.params.gains))


def test_each_method_improves_on_its_start(tiny):
    tuner, phi0 = tiny
    objective = tuner.objective(1)
    start = _loss(objective.losses(phi0[None]))
    np.testing.assert_allclose(start, tuner.baseline_loss(), rtol=1e-12)  # Table 2's loss, as the tuner scores it
    budget = Budget(rollouts=60.0)
    for search in (random_search, cma_es, lambda *a, **k: cma_es(*a, scaling="box", **k)):
        trace = search(objective, phi0, budget, T_full=tuner.options.T, population=4, seed=1)
        assert trace.entries[0].score == pytest.approx(start, rel=1e-12)  # the start, scored as the tuner scores it
        assert trace.final.score < 0.9 * start, trace.method
        # the answer is a point that was evaluated: its loss is the score the trace reports
        np.testing.assert_allclose(_loss(objective.losses(trace.final.phi[None])), trace.final.score, rtol=1e-9)
        assert trace.final.diverged == 0
    trace = gradient_search(tuner, gradient_cost=3.0)
    assert trace.final.score < 0.9 * start and trace.final.diverged == 0


def test_the_ledger_counts_what_each_method_ran(tiny):
    tuner, phi0 = tiny
    objective = tuner.objective(1)
    B = tuner.options.batch
    assert rollout_cost(objective, tuner.options.T) == B
    assert rollout_cost(objective, 3 * tuner.options.T) == pytest.approx(B / 3)
    trace = random_search(objective, phi0, Budget(rollouts=50.0), T_full=tuner.options.T, population=4, seed=0)
    iterations = len(trace.entries) - 1
    assert trace.final.rollouts == B * (1 + 4 * iterations)  # the start, then 4 points an iteration
    assert trace.entries[-2].rollouts < 50.0 <= trace.final.rollouts  # stops at the first iteration past the budget
    ranked = [(e.diverged, e.score) for e in trace.entries]
    assert all(a >= b for a, b in itertools.pairwise(ranked))  # best so far never worsens, by (diverged, loss)
    # the gradient tuner without a population: the start's evaluation, then a gradient per step at 3 losses each
    g = gradient_search(Tuner(tuner.options), gradient_cost=3.0)
    assert len(g.entries) == 1 + tuner.options.steps
    assert g.final.rollouts == pytest.approx(B * (1 + 3.0 * tuner.options.steps))
    seconds = [e.seconds for e in g.entries]
    assert seconds == sorted(seconds)
    # both counts must be spent before a search stops
    assert not Budget(10.0, 5.0).spent(11.0, 4.0, 3) and not Budget(10.0, 5.0).spent(9.0, 6.0, 3) and Budget(10.0, 5.0).spent(10.0, 5.0, 3)


def test_points_rank_by_diverged_rollouts_then_loss():
    """One rule for every method: fewest diverged rollouts, then the lowest loss, however large
    (the old single-number score put a bounded point with a loss above 2·10⁶ below a point with a
    diverged rollout), a non-finite loss last among its count."""
    aux = {"loss": np.array([0.5, 3.0e6, 0.1, np.inf, 0.2, np.nan]), "diverged": np.array([0, 0, 1, 2, 2, 0])}
    assert list(order(*rank_key(aux))) == [0, 1, 5, 2, 4, 3]
    np.testing.assert_array_equal(ledger.bounded_losses(aux), [0.5, 3.0e6, np.inf, np.inf, np.inf, np.inf])


def _counted_programs(monkeypatch) -> dict:
    """Wrap the compiled programs an Objective and a tuner's start metrics run, counting their
    rollout-seconds by the shapes each call is given (B·T per point): an independent count of
    what ran, beside the ledger's."""
    ran = {"loss": 0.0, "gradient": 0.0}

    def wrap(name, kind, points_arg):
        original = getattr(objective_module, name)

        def counted(*args):
            if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(args)):
                return original(*args)  # traced inside another program: not a run
            config, keys = args[0], args[-3] if points_arg else args[2]
            points = args[-1].shape[0] if points_arg == "rows" else 1
            ran[kind] += ledger.batch_size(keys) * config.T * points
            return original(*args)

        monkeypatch.setattr(objective_module, name, counted)

    wrap("_population_losses", "loss", "rows")
    wrap("_evaluate", "gradient", "one")
    wrap("batch_metrics_jit", "loss", None)
    return ran


def test_the_ledger_counts_the_diverging_start_path(monkeypatch):
    """Table 2 diverging on every training rollout (the one-step-late force sensor under K_f = 140):
    the tuner scores its population, normalises by its median member, searches, and scores the
    chosen point's ISEs: the gradient's ledger is what the programs ran, to the rollout. (The old
    formula, by the options, counted 114 where 178 ran then: the population is scored twice. 186
    run now: the refinement's final scores come from the gradient program.)"""
    options = TuneOptions("smc", force_sensor="delay", bounds=(("Kf", 0.01, 200.0),), T=0.5, short_T=0.5, short_steps=0, steps=3,
                          batch=2, starts=32, keep=2, population_steps=2, spread=3.0)  # fmt: skip
    ran = _counted_programs(monkeypatch)
    tuner = Tuner(options)
    trace = gradient_search(tuner, gradient_cost=3.0)
    expected = (ran["loss"] + 3.0 * ran["gradient"]) / options.T
    assert tuner._start_diverges(tuner.stage(0)) and tuner.normaliser_phi is not None and trace.final.diverged == 0
    # the start's metrics, the 32 members scored twice (by Table 2's normalisers, which fail, then by
    # the median member's), 2 × 2 refining gradients and 2 final scores (by the gradient program),
    # the chosen point's metrics, 3 descent gradients: 1 + 64 + 1 = 66 losses and 4 + 2 + 3 = 9
    # gradients, each of 2 rollouts of T
    assert expected == pytest.approx(2 * (66 + 3.0 * 9), rel=1e-12)
    assert trace.final.rollouts == pytest.approx(expected, rel=1e-12)


def test_unit_box_maps_bounds_onto_the_unit_cube():
    from legjax.tuning import make_space

    space = make_space("sp", order=2)
    box = Scaling.unit_box(space)
    np.testing.assert_allclose(box.to_x(np.asarray(space.lower())), 0.0, atol=1e-15)
    np.testing.assert_allclose(box.to_x(np.asarray(space.upper())), 1.0, atol=1e-15)
    phi = np.asarray(space.encode(__import__("legjax").table2_gains("sp", 2)))
    np.testing.assert_allclose(box.to_phi(box.to_x(phi)), phi, rtol=1e-14)


def _job(seed: int, gradient_end: tuple[float, float], others: dict) -> dict:
    """A synthetic job: each method's entries (rollouts, seconds, answer) and its answers' held-out values."""
    def method(entries, losses):
        return {"entries": [{"rollouts": r, "seconds": s, "score": 1.0, "answer": a} for r, s, a in entries],
                "answers": [{"loss": v, "ise_theta1": None if v is None else 2 * v, "diverged": 0 if v is not None else 16} for v in losses]}  # fmt: skip

    r, s = gradient_end
    methods = {"gradient": method([(10, 1, 0), (r, s, 1)], [1.0, 0.5])}
    methods.update({name: method(*spec) for name, spec in others.items()})
    return {"scheme": "smc", "seed": seed, "methods": methods, "gradient_cost": {"ratio": 3.0}, "test_seeds": [500, 501]}


def test_the_table_reads_each_method_off_at_the_paired_budget():
    from legjax.tuning import compare_report as compare
    # CMA-ES passes the gradient's rollouts (100) before its seconds (10); random search diverges until its end
    cma = ([(10, 0.5, 0), (100, 4.0, 1), (300, 10.0, 2), (400, 13.0, 3)], [2.0, 0.8, 0.3, 0.2])
    rnd = ([(10, 0.5, 0), (500, 12.0, 1)], [None, 0.9])
    results = [_job(seed, (100, 10.0), {"cma-es": cma, "cma-es-box": cma, "random": rnd}) for seed in range(3)]
    rows = {r["method"]: r for r in compare.table_rows(results)}
    assert rows["gradient"]["loss_at_rollouts"] == rows["gradient"]["loss_at_end"] == 0.5
    assert rows["cma-es"]["loss_at_rollouts"] == 0.8  # the answer after 100 rollouts
    assert rows["cma-es"]["loss_at_seconds"] == 0.3  # after 10 s
    assert rows["cma-es"]["loss_at_end"] == 0.2 and rows["cma-es"]["ise_theta1_at_end"] == 0.4
    assert math.isnan(rows["random"]["loss_at_rollouts"]) and rows["random"]["loss_at_rollouts_none"] == 3
    assert rows["random"]["loss_at_end"] == 0.9 and rows["random"]["rollouts_median"] == 500
    text = compare.format_table(list(rows.values()), results)
    assert f"| {compare.LABELS['cma-es']} | 400 | 13 | 0.8 (0.8–0.8) | 0.3 (0.3–0.3) | 0.2 (0.2–0.2) |" in text


def test_cma_es_draws_from_a_stream_no_rollout_uses():
    """CMA-ES with optimizer seed s starts from a key of its own tag, not from training rollout s's
    key, nor any of that key's streams (disturbance, plant, delay, noise), nor their splits."""
    import jax

    from legjax.disturbance import DELAY_STREAM, DISTURBANCE_STREAM, NOISE_STREAM, PLANT_STREAM
    from legjax.tuning.derivative_free import optimizer_key

    for seed in range(8):
        mine = optimizer_key(seed)
        used = [jax.random.PRNGKey(seed), *jax.random.split(jax.random.PRNGKey(seed))]
        used += [jax.random.fold_in(jax.random.PRNGKey(seed), s) for s in (DISTURBANCE_STREAM, PLANT_STREAM, DELAY_STREAM, NOISE_STREAM)]
        assert all(not np.array_equal(np.asarray(mine), np.asarray(k)) for k in used), seed
        assert not any(np.array_equal(np.asarray(k), np.asarray(u)) for k in jax.random.split(mine) for u in used), seed
