"""Gain formulas of Eqs. (17), (25), (26) and the closed-loop behaviour they promise."""

import jax.numpy as jnp
import numpy as np
import pytest

import legjax
from legjax.controllers.ladrc import LADRCGains, controller_gains, leso_discrete, leso_matrices, observer_gains
from legjax.controllers.smc import sliding_surface


def test_eq_17_reproduces_table_2_mpc_gains():
    gains = legjax.mpc_gains_from_horizon(0.36, 0.0)
    np.testing.assert_allclose(float(gains.k1), 15.43, atol=5e-3)
    np.testing.assert_allclose(float(gains.k2), 5.556, atol=5e-4)
    assert float(gains.k3) == float(gains.k1)
    # Table 2 rounds them down to 15.42 and 5.55.
    table = legjax.table2_gains("mpc")
    assert abs(float(table.k1) - float(gains.k1)) < 0.02 and abs(float(table.k2) - float(gains.k2)) < 0.01


def test_eq_17_is_the_minimiser_of_the_predicted_cost():
    """v* = argmin e_r1² + μ ė_r1² over the Eq. (16) prediction, found numerically."""
    horizon, mu, theta_d, theta, dtheta = 0.36, 0.05, 0.7, 0.2, -0.4

    def cost(v):
        dtheta_next = v * horizon + dtheta
        theta_next = 0.5 * v * horizon**2 + dtheta * horizon + theta
        return (theta_d - theta_next) ** 2 + mu * dtheta_next**2

    from scipy.optimize import minimize_scalar

    v_star = minimize_scalar(cost, tol=1e-12).x
    g = legjax.mpc_gains_from_horizon(horizon, mu)
    np.testing.assert_allclose(float(g.k3) * theta_d - float(g.k1) * theta - float(g.k2) * dtheta, v_star, rtol=1e-6)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 6])
def test_leso_gains_are_binomial_and_place_all_poles_at_minus_omega_o(order):
    omega_o = 7.0
    beta = np.asarray(observer_gains(jnp.asarray(omega_o), order))
    np.testing.assert_allclose(beta, np.poly(-omega_o * np.ones(order + 1))[1:], rtol=1e-12)
    gains = LADRCGains(jnp.asarray(omega_o), jnp.asarray(3.0), jnp.asarray(2.0), jnp.zeros(order + 1))
    A_E, _ = leso_matrices(gains, order)
    np.testing.assert_allclose(np.poly(np.asarray(A_E)), np.poly(-omega_o * np.ones(order + 1)), rtol=1e-9)


@pytest.mark.parametrize("order", [1, 2, 4])
def test_controller_gains_are_the_coefficients_of_s_plus_omega_c_to_the_n(order):
    omega_c = 10.0
    beta = np.asarray(controller_gains(jnp.asarray(omega_c), order))
    coeffs = np.poly(-omega_c * np.ones(order))  # s^N + … + ω_c^N
    np.testing.assert_allclose(beta[:order], coeffs[::-1][:order], rtol=1e-12)
    assert beta[order] == 1.0


def test_leso_tracks_a_chain_of_integrators():
    """Driven by the output of z^(N) = b0 u + Γ with a constant Γ, the LESO's states converge to
    (z, ż, …, Γ)."""
    order, b0, gamma, dt = 2, 2.0, -1.5, 1e-3
    gains = LADRCGains(jnp.asarray(20.0), jnp.asarray(5.0), jnp.asarray(b0), jnp.zeros(order + 1))
    leso = leso_discrete(gains, order, dt, "zoh")
    state, z = np.array([0.3, 0.0]), jnp.zeros(order + 1)
    for k in range(3000):
        u = np.sin(k * dt)
        z = leso.phi @ z + leso.gamma_u * u + leso.gamma_y * state[0]
        state = state + dt * np.array([state[1], b0 * u + gamma])
    np.testing.assert_allclose(np.asarray(z), [state[0], state[1], gamma], rtol=5e-3, atol=5e-3)


def test_sliding_surface_and_smc_convergence():
    """Eqs. (20)-(22): without disturbance the SMC drives r1 and then e1 to zero."""
    assert float(sliding_surface(jnp.asarray(2.0), jnp.asarray(-1.0), jnp.asarray(0.3))) == pytest.approx(-0.4)
    traj = legjax.run("smc", disturbance="none", T=30.0).trajectory
    e1 = np.asarray(traj.theta_ref[:, 0] - traj.theta[:, 0])
    assert abs(e1[0]) == pytest.approx(1.0)
    assert np.max(np.abs(e1[-2000:])) < 1e-3 * np.max(np.abs(e1))


def test_force_error_scales_as_one_over_one_plus_kf():
    """Lᵀ Jᵀ = 0, so K_f does not move the leg, and the exact loop gives e_f = −f0 / (1 + K_f):
    (1 + K_f)·e_f is the same trajectory for every K_f (MODEL.md §2)."""
    runs = {}
    for Kf in (140.0, 20.0):
        config, params = legjax.configure("smc", disturbance="step", T=8.0)
        params = params._replace(gains=params.gains._replace(Kf=jnp.asarray(Kf)))
        runs[Kf] = legjax.rollout(config, params)
    a, b = runs[140.0], runs[20.0]
    np.testing.assert_allclose(np.asarray(a.theta), np.asarray(b.theta), atol=1e-12)
    regular = np.asarray(a.regular)
    ea = 141.0 * np.asarray(a.f_ref - a.f)[regular]
    eb = 21.0 * np.asarray(b.f_ref - b.f)[regular]
    np.testing.assert_allclose(ea, eb, rtol=1e-9, atol=1e-8)
    assert np.max(np.abs(ea)) > 1.0  # f0 is not trivially zero
