"""The linearised loop (legjax.linear) against independent computations: the nonlinear simulator
(finite differences, the delay at which the loop starts to grow), the eigenvalues of the loop with
its delay lines as states, python-control's margins; and the margins command's bad input."""

import json
import math

import numpy as np
import pytest

from legjax import linear
from legjax.run import configure


@pytest.fixture(scope="module")
def sp():
    config, params = configure("sp", disturbance="none")
    return config, params, linear.linearize(config, params)


@pytest.fixture(scope="module")
def ladrc():
    config, params = configure("ladrc", disturbance="none")
    return config, params, linear.linearize(config, params)


def test_the_equilibrium_holds_and_the_step_response_is_the_simulators_to_1_percent(sp):
    config, params, lin = sp
    n = 5000  # 5 s
    base = linear.equilibrium_rollout(config, params, lin, n)
    assert np.max(np.abs(base - lin.theta1)) < 1e-9  # the nonlinear loop stays where Newton put it
    eps = 1e-4
    finite_difference = (linear.equilibrium_rollout(config, params, lin, n, reference_step=eps) - base) / eps
    response = linear.step_response(lin, n)
    assert np.max(finite_difference) > 0.5  # the step moves θ1 (the comparison is not of two zeros)
    assert np.max(np.abs(response - finite_difference)) < 0.01 * np.max(np.abs(finite_difference))


@pytest.mark.parametrize("delay, unstable", [(0.04, False), (0.06, True)])
def test_the_argument_principle_counts_the_roots_of_the_loop_with_its_delay_lines_as_states(ladrc, delay, unstable):
    _, _, lin = ladrc
    eigenvalues = np.linalg.eigvals(linear.augmented(lin, {"measurement": delay}))
    outside = int(np.sum(np.abs(eigenvalues) >= 1.0))
    assert (outside > 0) == unstable
    assert linear.unstable_roots(lin, {"measurement": delay}) == outside


def test_the_delay_interval_ends_where_the_loop_with_its_delay_lines_turns_unstable(ladrc):
    _, _, lin = ladrc
    m = linear.margins(lin)
    hi = m.delay_interval[1]
    assert 0.03 < hi < 0.08
    # The classical delay margin PM/ω_gc (one gain crossover here) is the interval's end.
    assert len(m.gain_crossovers) == 1
    assert math.isclose(m.delay_margin, math.radians(m.pm) / m.wgc, rel_tol=1e-12)
    assert math.isclose(hi, m.delay + m.delay_margin, rel_tol=1e-12)
    inside, outside = math.floor(hi / lin.dt) * lin.dt, math.ceil(hi / lin.dt) * lin.dt  # whole steps either side
    radius = [np.max(np.abs(np.linalg.eigvals(linear.augmented(lin, {"measurement": d})))) for d in (inside, outside)]
    assert radius[0] < 1.0 < radius[1]


def test_the_predicted_delay_boundary_holds_in_the_nonlinear_simulator(sp):
    config, params, lin = sp
    m = linear.margins(lin)
    assert m.stable and m.delay_interval[0] == 0.0
    hi = m.delay_interval[1]
    n = 100_000  # 100 s
    ratios = [linear.growth_ratio(linear.equilibrium_rollout(config, params, lin, n, delays={"measurement": f * hi}, disturbance=(1.0, 0.0)))
              for f in (0.9, 1.1)]  # fmt: skip
    assert ratios[0] < 1.0 < ratios[1]  # decays 10 % inside, grows 10 % outside


def test_margins_equal_python_controls_on_the_exported_frequency_response(sp, ladrc):
    control = pytest.importorskip("control")
    from legjax.linear import to_control

    for _, _, lin in (sp, ladrc):
        omega = np.linspace(0.01, 60.0, 6000)  # the band of the crossovers; python-control splines through it
        m = linear.margins(lin, omega=omega)
        models = to_control(lin, omega=omega)
        assert models.opened.dt == lin.dt and models.opened.nstates == len(lin.states)
        gm, pm, sm, wpc, wgc, _ = control.stability_margins(models.loop)
        for ours, theirs in ((m.gm, gm), (m.pm, pm), (m.sm, sm), (m.wpc, wpc), (m.wgc, wgc)):
            assert math.isclose(ours, theirs, rel_tol=1e-6), (ours, theirs)


def test_the_opened_state_space_is_the_channels_response(ladrc):
    pytest.importorskip("control")
    from legjax.linear import to_control

    _, _, lin = ladrc
    omega = np.array([0.3, 3.0, 30.0])
    models = to_control(lin, omega=np.linspace(0.01, 60.0, 600))
    i = lin.channels.index("measurement")
    theirs = models.opened(np.exp(1j * omega * lin.dt))[i, i]
    np.testing.assert_allclose(theirs, linear.channel_response(lin, omega)[:, i, i], rtol=1e-9)


def test_the_margins_command_writes_json_and_refuses_bad_input(tmp_path, capsys):
    from legjax import margins

    out = tmp_path / "m.json"
    assert margins.main(["--scheme", "ladrc", "--json", str(out)]) == 0
    body = json.loads(out.read_text())
    assert body["stable"] and body["break_at"] == "measurement" and 0.03 < body["delay_interval"][1] < 0.08
    assert "phase margin" in capsys.readouterr().out
    for argv, needle in ((["--scheme", "sp", "--operating-point", "0.01"], "singularity"),
                         (["--scheme", "smc", "--break-at", "measurement"], "no outer loop"),
                         (["--scheme", "sp", "--json", str(tmp_path / "m.txt")], ".json"),
                         (["--scheme", "rhmpc"], "invalid choice")):  # fmt: skip
        assert margins.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err


def test_the_predictor_delay_is_its_own_leaf():
    config, params = configure("sp", predictor_delay=2.5)
    assert float(params.predictor_delay) == 2.5 and float(params.sensor_delay) == 2.0 and config.max_delay == 2.5
    with pytest.raises(ValueError, match="only to scheme 'sp'"):
        configure("ladrc4", predictor_delay=1.0)
    from legjax.studies.montecarlo import Study, fingerprint

    config, params = configure("sp", delay=2.4, predictor_delay=2.0)
    assert fingerprint(Study(config, params, n=4, predictor_delay=2.0)) != fingerprint(Study(config, params, n=4))
    with pytest.raises(ValueError, match="predictor_delay"):
        Study(config, params, n=4, predictor_delay=3.0)  # beyond the delay lines


def test_the_loop_at_the_measurement_is_the_series_of_controller_and_plant(ladrc):
    _, _, lin = ladrc
    omega = np.geomspace(1e-3, 3e3, 200)
    controller = linear.transfer(lin, omega, "measurement", "command")
    plant = linear.transfer(lin, omega, "command", "measurement", closed=("encoder",))
    np.testing.assert_allclose(-controller * plant, linear.loop_response(lin, omega), rtol=1e-10)


def test_the_traced_sensitivity_peak_is_the_margins_and_its_derivative_the_finite_differences(ladrc):
    import jax

    config, params, lin = ladrc
    omega = np.geomspace(0.01, 60.0, 2000)

    def peak(omega_c):
        return linear.sensitivity_peaks(config, params._replace(gains=params.gains._replace(omega_c=omega_c)), [0.0], omega)[0]

    w = params.gains.omega_c
    assert math.isclose(float(jax.jit(peak)(w)), linear.margins(lin).ms, rel_tol=1e-4)  # the grid's max against the refined one
    delayed = float(linear.sensitivity_peaks(config, params, [0.03], omega)[0])  # the true delay's phasor
    assert math.isclose(delayed, linear.margins(lin, delays={"measurement": 0.03}).ms, rel_tol=1e-4)
    h = 1e-5 * float(w)
    finite_difference = (float(jax.jit(peak)(w + h)) - float(jax.jit(peak)(w - h))) / (2 * h)
    derivative = float(jax.jit(jax.jacfwd(peak))(w))
    assert abs(finite_difference) > 1e-5  # ω_c moves the peak
    assert math.isclose(derivative, finite_difference, rel_tol=1e-5)


@pytest.mark.parametrize("scheme", ["ladrc", "smc"])
def test_the_gain_margin_is_the_loop_gain_factor_that_puts_a_root_on_the_unit_circle(ladrc, scheme):
    """Scaling the broken channel's read by k scales L by k: the root count changes between
    k = gm·(1 ∓ 3 %). smc's leg is open-loop unstable with its encoder cut, and its phase crossover
    is at ω = 0, where L is real and no sign change brackets it."""
    lin = ladrc[2] if scheme == "ladrc" else linear.linearize(*configure("smc", disturbance="none"))
    m = linear.margins(lin)
    b = lin.channels.index(m.break_at)

    def roots(k):
        B = lin.B.copy()
        B[:, b] *= k
        return linear.unstable_roots(lin._replace(B=B))

    assert m.stable and math.isfinite(m.gm)
    closer, beyond = (0.97, 1.03) if m.gm > 1 else (1.03, 0.97)
    assert roots(closer * m.gm) == 0 and roots(beyond * m.gm) > 0


def test_the_lower_end_of_a_delay_interval_is_where_the_root_count_changes():
    """The paper-scenario tuned sp loses stability below its interval too (issue 24 saw 1.0 s
    diverge): the lower end, from the gain crossovers' phase, against the argument principle."""
    config, params = configure("sp", disturbance="none", gains="experiments/tuning/sp/gains.json", predictor="model",
                               force_sensor="lowpass")  # fmt: skip
    lin = linear.linearize(config, params)
    m = linear.margins(lin)
    lo, hi = m.delay_interval
    assert 1.0 < lo < 2.0 < hi < 3.0
    for end in (lo, hi):
        inside, outside = (1.02 * end, 0.98 * end) if end == lo else (0.98 * end, 1.02 * end)
        assert linear.unstable_roots(lin, {"measurement": inside}) == 0
        assert linear.unstable_roots(lin, {"measurement": outside}) > 0
