"""The LADRC's reference feedforward k_rf (controllers.ladrc.ladrc_control's tracking form)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import legjax
from legjax.controllers.ladrc import LADRCGains, controller_gains, ladrc_control
from legjax.metrics import rollout_metrics
from legjax.reference import ReferenceParams, reference, theta1_derivatives
from legjax.tuning.space import available


def _reference_params():
    return ReferenceParams(*(jnp.asarray(v) for v in (0.4, 0.7, 1.6, 40.0, 0.9)))


@pytest.mark.parametrize("t", [0.0, 0.37, 5.2])
def test_theta1_derivatives_are_the_time_derivatives_of_the_reference(t):
    """Against forward-mode derivatives of reference(θ1d) in t, to the fourth order."""
    params = _reference_params()
    f = lambda t: reference(params, t).theta1  # noqa: E731
    expected = []
    for _ in range(4):
        f = jax.grad(f)
        expected.append(float(f(jnp.asarray(t))))
    got = theta1_derivatives(params, reference(params, jnp.asarray(t)), 4)
    np.testing.assert_allclose([float(v) for v in got], expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("order", [1, 2, 4])
def test_the_tracking_form_makes_the_leso_model_follow_the_reference(order):
    """On the LESO's own model z^(N) = Γ + b0 u, with the states known (ẑ_i = z^(i−1), ẑ_{N+1} = Γ)
    and z on the reference, k_rf = 1 gives z^(N) = r^(N): the error stays at zero. Eq. (27)
    (k_rf = 0) does not, and its law is the formula of the paper."""
    rng = np.random.default_rng(order)
    gains = LADRCGains(jnp.asarray(7.0), jnp.asarray(3.0), jnp.asarray(2.5), jnp.zeros(order + 1))
    beta_c = tuple(controller_gains(gains.omega_c, order))
    r = rng.normal(size=order + 1)  # r, r', …, r^(N)
    gamma = rng.normal()
    z = tuple(jnp.asarray(v) for v in (*r[:order], gamma))
    u = ladrc_control(gains, beta_c, z, jnp.asarray(r[0]), tuple(jnp.asarray(v) for v in r[1:]))
    assert float(gamma + gains.b0 * u) == pytest.approx(r[order], rel=1e-12, abs=1e-12)
    u27 = ladrc_control(gains, beta_c, z, jnp.asarray(r[0]))
    paper = -(sum(float(beta_c[i]) * float(z[i]) for i in range(1, order + 1)) + float(beta_c[0]) * (float(z[0]) - r[0])) / 2.5
    assert float(u27) == pytest.approx(paper, rel=1e-12)
    assert abs(float(gamma + gains.b0 * u27) - r[order]) > 1e-3
    # Off the reference, with k_rf = 0.4: b0 u = −(β_c(1)(ẑ1 − r) + Σ_{2≤i≤N} β_c(i)(ẑ_i − k r^(i−1)) + ẑ_{N+1} − k r^(N)).
    zr, k = rng.normal(size=order + 1), 0.4
    u = ladrc_control(gains, beta_c, tuple(jnp.asarray(v) for v in zr), jnp.asarray(r[0]), tuple(jnp.asarray(k * v) for v in r[1:]))
    b = [float(v) for v in beta_c]
    expected = -(b[0] * (zr[0] - r[0]) + sum(b[i] * (zr[i] - k * r[i]) for i in range(1, order)) + zr[order] - k * r[order]) / 2.5
    assert float(u) == pytest.approx(expected, rel=1e-12)


def _sp(k_rf):
    config = legjax.Config("sp", T=3.0, predictor="model", order=2, z0_mode="relative")
    params = legjax.default_params(config)
    gains = params.gains._replace(omega_o=jnp.asarray(20.0), omega_c=jnp.asarray(8.0), b0=jnp.asarray(10.0),
                                  z0=jnp.zeros(3), k_pv=jnp.asarray(1.0), k_ff=jnp.asarray(1.0), k_rf=jnp.asarray(k_rf))  # fmt: skip
    return config, params._replace(gains=gains)


def test_k_rf_takes_out_the_reference_lag():
    """With the model predictor on the nominal plant, the LESO sees θ̂1 and the loop is the tracking
    problem the form was made for: over the last 2 s of 4 the mean square error of θ1 is 0.063 rad²
    with Eq. (27) (ω_c = 8 rad/s lags θ1d = 0.5 + 0.8 sin t) and 0.0038 with k_rf = 1 (measured)."""
    config, params = _sp(0.0)
    config = dataclasses.replace(config, T=4.0)

    def tail_mse(k_rf):
        theta1 = np.asarray(legjax.rollout(config, params._replace(gains=params.gains._replace(k_rf=jnp.asarray(k_rf)))).theta)[:, 0]
        t = np.arange(theta1.size) * config.dt
        tail = t >= config.T - 2.0
        return float(np.mean((theta1[tail] - (0.5 + 0.8 * np.sin(t[tail]))) ** 2))

    assert tail_mse(1.0) < 0.25 * tail_mse(0.0)


def test_k_rf_gradient_matches_finite_differences():
    config, params = _sp(0.5)

    def loss(k_rf):
        return rollout_metrics(config, params._replace(gains=params.gains._replace(k_rf=k_rf)))["ise_theta1"]

    k, h = jnp.asarray(0.5), 1e-5
    grad = float(jax.jit(jax.grad(loss))(k))
    fd = (float(loss(k + h)) - float(loss(k - h))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-5)
    assert grad != 0.0


def test_k_rf_is_checked_and_tuned_only_where_asked():
    config, params = _sp(0.0)
    with pytest.raises(ValueError, match=r"gain k_rf=1\.5 must be in \[0, 1\]"):
        legjax.rollout(config, params._replace(gains=params.gains._replace(k_rf=jnp.asarray(1.5))))
    assert "k_rf" not in available("sp", 2, force_integral=True, smith_filter=True)
    assert "k_rf" in available("sp", 2, force_integral=True, smith_filter=True, reference_feedforward=True)
    assert "k_rf" not in available("smc", reference_feedforward=True)
    from legjax.tuning import TuneOptions

    with pytest.raises(ValueError, match="reference_feedforward applies only to the LADRC schemes"):
        TuneOptions("smc", reference_feedforward=True).check()
