"""`legjax.ahead`: a program compiled on the worker thread is the one the run's call then runs
without compiling, with the same values; queued and running programs are taken over or waited for;
failures fall back to the run's own compile; and the tuner's and the evaluation's lists of programs
cover what their calls compile (nothing is left to compile on the main thread)."""

import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from legjax.ahead import THREAD_NAME, CompileAhead, Precompilable, precompilable
from legjax.profiling import RunProfile


def _compiled_on_main(prof: RunProfile, names=None) -> list[str]:
    return [p.name for p in prof.programs if not p.ahead and p.compile_s > 0 and (names is None or p.name in names)]


@precompilable(static_argnums=(0,))
def _poly(n: int, x, y):
    return jnp.sum(jnp.stack([x**k for k in range(n)]), axis=0) @ y


def test_a_program_compiled_ahead_runs_without_compiling_and_gives_the_same_values():
    x, y = jnp.linspace(0.0, 1.0, 12).reshape(3, 4), jnp.ones((4, 2))
    with RunProfile() as prof, CompileAhead() as ahead:
        ahead.submit(_poly, 5, jnp.zeros((3, 4)), jnp.zeros((4, 2)))  # types stand in for values
        ahead.join()
        with prof.phase("call"):
            out = _poly(5, x, y)
        with prof.phase("other shapes"):
            _poly(5, x[:2], y)
    assert ahead.compiled == 1 and not ahead.failures
    ahead_names = [(p.name, p.ahead) for p in prof.programs if p.compile_s > 0]
    assert ("_poly", True) in ahead_names
    assert [p.phase for p in prof.programs if p.name == "_poly" and not p.ahead] == ["other shapes"]  # the call compiled nothing
    expected = sum(np.asarray(x) ** k for k in range(5)) @ np.asarray(y)
    np.testing.assert_allclose(np.asarray(out), expected, rtol=1e-14)


def test_static_arguments_and_dtypes_key_the_program():
    key = _poly.key
    x = jnp.zeros((3, 4))
    assert key((5, x, x.T), {}) == key((5, jnp.ones((3, 4)), x.T), {})
    assert key((5, x, x.T), {}) != key((6, x, x.T), {})
    assert key((5, x, x.T), {}) != key((5, x.astype(jnp.float32), x.T), {})
    assert key((5, x, x.T), {}) != key((5, x[:2], x.T), {})
    weak = jnp.asarray(1.0)
    assert jax.typeof(weak).weak_type and key((5, weak, x), {}) != key((5, jnp.asarray(1.0, dtype=weak.dtype), x), {})


class _Gated(Precompilable):
    """Its lowering waits for `gate`: a compile that is running while the test calls."""

    def __init__(self, gate: threading.Event):
        super().__init__(jax.jit(lambda x: jnp.cumsum(x) * 2.0))
        self.gate = gate
        self.lowering = threading.Event()

    def lower(self, *args, **kwargs):
        self.lowering.set()
        assert self.gate.wait(30)
        return super().lower(*args, **kwargs)


def test_a_call_waits_for_its_program_while_the_worker_compiles_it():
    gate = threading.Event()
    fn = _Gated(gate)
    with CompileAhead() as ahead:
        ahead.submit(fn, jnp.zeros(6))
        assert fn.lowering.wait(30)
        threading.Timer(0.2, gate.set).start()
        start = time.perf_counter()
        out = fn(jnp.arange(6.0))
        assert time.perf_counter() - start >= 0.15  # it waited for the worker
    assert ahead.waited == 1 and ahead.taken == 0 and ahead.compiled == 1
    np.testing.assert_array_equal(np.asarray(out), 2.0 * np.cumsum(np.arange(6.0)))


def test_a_call_takes_its_program_out_of_the_queue_and_compiles_it_itself():
    hold = threading.Event()
    with CompileAhead() as ahead:
        ahead.defer(lambda: hold.wait(30))  # the worker is busy: the submission stays queued
        ahead.submit(_poly, 3, jnp.zeros((2, 2)), jnp.zeros((2, 2)))
        out = _poly(3, jnp.eye(2), jnp.ones((2, 2)))
        hold.set()
        ahead.join()
    assert ahead.taken == 1 and ahead.compiled == 0
    np.testing.assert_allclose(np.asarray(out), (np.ones((2, 2)) + 2 * np.eye(2)) @ np.ones((2, 2)))


@precompilable
@jax.jit
def _shape_checked(x):
    if x.shape[0] != 3:
        raise ValueError(f"length {x.shape[0]}, not 3")
    return x + 1.0


def test_a_failing_submission_is_recorded_and_the_call_raises_its_own_error():
    with CompileAhead() as ahead:
        ahead.submit(_shape_checked, jnp.zeros(4))
        ahead.join()
        assert len(ahead.failures) == 1 and "length 4, not 3" in ahead.failures[0]
        with pytest.raises(ValueError, match="length 4, not 3"):
            _shape_checked(jnp.zeros(4))
    with pytest.raises(TypeError, match="not precompilable"):
        CompileAhead().submit(jax.jit(lambda x: x), 1.0)


def test_close_stops_the_worker_and_later_submissions_do_nothing():
    ahead = CompileAhead()
    with ahead:
        assert any(t.name == THREAD_NAME for t in threading.enumerate())
    assert not ahead._thread.is_alive()
    ahead.submit(_poly, 2, jnp.zeros((2, 2)), jnp.zeros((2, 2)))
    assert ahead.compiled == 0 and not ahead._queue


def test_the_tuners_programs_are_the_ones_its_population_and_steps_compile():
    from legjax.tuning import TuneOptions, Tuner

    options = TuneOptions(
        "smc", T=0.3, short_T=0.2, steps=2, short_steps=1, batch=2, starts=3, keep=2, population_steps=1, seed=11
    )
    tuner = Tuner(options)
    names = {"_evaluate", "_population_losses", "batch_metrics"}
    with CompileAhead() as ahead, RunProfile() as prof:
        ahead.submit_all(tuner.programs())
        ahead.join()
        assert ahead.compiled == len(tuner.programs()) == 5 and not ahead.failures
        with prof.phase("run"):
            state, opt_state = tuner.initial()
            while not tuner.done(state):
                state, opt_state, _ = tuner.step(state, opt_state)
    assert state.step == 2
    assert _compiled_on_main(prof, names) == []


def test_the_evaluations_programs_are_the_ones_it_compiles():
    from legjax.rollout import rollout
    from legjax.scenarios import apply
    from legjax.studies.adversary import worst_case
    from legjax.tuning import TuneOptions, Tuner
    from legjax.tuning.evaluation import evaluate, programs
    from legjax.tuning.report import held_out

    options = TuneOptions(
        "smc", T=0.3, short_T=0.2, steps=1, short_steps=0, batch=2, test=3, scenario="realistic", adversary=True
    )
    tuner = Tuner(options)
    names = {"batch_metrics", "_objective", "_rollout"}
    with CompileAhead() as ahead, RunProfile() as prof:
        ahead.submit_all(programs(tuner))
        ahead.join()
        assert not ahead.failures
        with prof.phase("evaluation"):
            held_out(tuner, tuner.params.gains)
            found = evaluate(tuner, tuner.params.gains)
            heldout = found["heldout"]
            worst_case(tuner.config, tuner.params, options.family, heldout.keys, heldout.knobs, np.arange(3.0), starts=1, steps=1)
            knobs = jax.tree_util.tree_map(lambda v: v[0], heldout.knobs)
            rollout(tuner.config, apply(tuner.params, knobs), heldout.keys[0])  # tune_finish.plot_scenario's
    assert {p.name for p in prof.programs if p.ahead} >= names  # what was compiled ahead …
    assert _compiled_on_main(prof, names) == []  # … is all the evaluation needed


def test_an_interrupted_run_says_why_it_waits_for_the_worker(capsys):
    from legjax.tune import _closing_ahead

    gate = threading.Event()
    fn = _Gated(gate)
    with CompileAhead() as ahead:
        ahead.submit(fn, jnp.zeros(3))
        assert fn.lowering.wait(30) and ahead.busy
        _closing_ahead(ahead)
        gate.set()
    _closing_ahead(ahead)  # idle now: nothing to say
    _closing_ahead(None)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "waiting for the program being compiled ahead" in lines[0] and "--no-compile-ahead" in lines[0]
