"""The receding-horizon MPC (`--scheme rhmpc`) against an independent NumPy + OSQP implementation.

The NumPy side shares no code with legjax: its leg is reference_impl's KKT-system RK4, its
Jacobians are central differences of that step (legjax: `jax.jacfwd`), and its QPs are solved by
OSQP's C library to 1e-10 (legjax: jaxopt's BoxOSQP on a fixed, warm-started budget).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_impl as ref

import legjax
from legjax.checks import InputError
from legjax.controllers import rhmpc

T = 2.0  # s: 200 control intervals, from the start-up transient into tracking


def _references(t):
    return 0.5 + 0.8 * np.sin(t), 0.8 * np.cos(t), 50.0 * np.cos(t)


def _jacobians(f, x, tau, eps=1e-6):
    """Central differences of f(x (2,), τ (2,)) → (m,) with respect to x and τ."""
    jx = np.stack([(f(x + eps * e, tau) - f(x - eps * e, tau)) / (2 * eps) for e in np.eye(2)], axis=-1)
    jt = np.stack([(f(x, tau + eps * e) - f(x, tau - eps * e)) / (2 * eps) for e in np.eye(2)], axis=-1)
    return jx, jt


def numpy_qp(weights, x, plan, tau_prev, t, limit, H, Nu, interval):
    """The QP of controllers.rhmpc's docstring, from the equations: (P, p) in u = τ_U/τ_max, with
    the same normalisation tr P = 2 N_u."""
    q_theta, q_dtheta, q_f, r_dtau = weights
    n = 2 * Nu
    move = [min(i, Nu - 1) for i in range(H)]
    ahead = np.concatenate([plan[1:], plan[-1:]])
    tau_bar = ahead[move]

    def step(x, tau):
        return ref.rk4(x, tau, interval)

    def force(x, tau):
        return np.array([ref.accel_and_force(x, tau)[1]])

    x_bar = [x]
    for i in range(H):
        x_bar.append(step(x_bar[-1], tau_bar[i]))
    x_bar = np.array(x_bar)
    E = [np.eye(n)[2 * move[i] : 2 * move[i] + 2] for i in range(H)]
    S, c = [np.zeros((2, n))], [np.zeros(2)]
    rows, offsets = [], []
    for i in range(H):
        A, B = _jacobians(step, x_bar[i], tau_bar[i])
        Fx, Ft = _jacobians(force, x_bar[i], tau_bar[i])
        _, _, fd = _references(t + i * interval)
        w = math.sqrt(q_f) * math.sin(x_bar[i, 0])
        rows.append(w * (Fx @ S[i] + Ft @ E[i]))
        offsets.append(w * (force(x_bar[i], tau_bar[i]) + Fx @ c[i] - Ft @ tau_bar[i] - fd))
        S.append(A @ S[i] + B @ E[i])
        c.append(A @ c[i] - B @ tau_bar[i])
        th_d, dth_d, _ = _references(t + (i + 1) * interval)
        rows += [math.sqrt(q_theta) * S[-1][:1], math.sqrt(q_dtheta) * S[-1][1:]]
        offsets += [
            math.sqrt(q_theta) * (x_bar[i + 1, :1] + c[-1][:1] - th_d),
            math.sqrt(q_dtheta) * (x_bar[i + 1, 1:] + c[-1][1:] - dth_d),
        ]
    for j in range(Nu):
        D = np.eye(n)[2 * j : 2 * j + 2] - (np.eye(n)[2 * j - 2 : 2 * j] if j else 0.0)
        rows.append(math.sqrt(r_dtau) * D)
        offsets.append(-math.sqrt(r_dtau) * tau_prev if j == 0 else np.zeros(2))
    R, r0 = np.concatenate(rows) * limit, np.concatenate(offsets)
    P, p = R.T @ R, R.T @ r0
    scale = np.trace(P) / n
    return P / scale, p / scale


def osqp_box(P, p, iterations=200000):
    n = p.shape[0]
    # The two tests that use OSQP skip without it (the [test] extra installs it); the others need only legjax.
    osqp = pytest.importorskip("osqp")
    scipy_sparse = pytest.importorskip("scipy.sparse")
    solver = osqp.OSQP()
    solver.setup(scipy_sparse.csc_matrix(np.triu(P)), p, scipy_sparse.identity(n, format="csc"), -np.ones(n), np.ones(n),
                 eps_abs=1e-11, eps_rel=1e-11, max_iter=iterations, polishing=True, verbose=False)  # fmt: skip
    result = solver.solve(raise_error=False)
    assert result.info.status_val in (1, 2), result.info.status  # solved (or solved inaccurately)
    return result.x


def numpy_closed_loop(weights, d, dt, limit, H, Nu, m):
    """The closed loop in plain NumPy with OSQP: re-plan every m steps, hold the first move."""
    x = np.array([1.5, 0.0])
    plan = np.zeros((Nu, 2))
    theta1, tau_out = [], []
    for k in range(d.shape[0]):
        if k % m == 0:
            P, p = numpy_qp(weights, x, plan, plan[0], k * dt, limit, H, Nu, m * dt)
            plan = limit * np.clip(osqp_box(P, p), -1.0, 1.0).reshape(Nu, 2)
        theta1.append(x[0])
        tau_out.append(plan[0].copy())
        x = ref.rk4(x, plan[0] + d[k], dt)
    return np.array(theta1), np.array(tau_out)


@pytest.fixture(scope="module")
def run():
    return legjax.run("rhmpc", disturbance="uniform", T=T, seed=3)


WEIGHTS = ("q_theta", "q_dtheta", "q_f", "r_dtau")  # the QP's cost weights (k_d acts only offset-free)


def _weights(params):
    return [float(getattr(params.gains, name)) for name in WEIGHTS]


def test_the_qps_agree_with_an_independent_construction_solved_by_osqp(run):
    """At states along legjax's closed loop, the condensed QP built from jacfwd equals the one
    built from finite differences of the KKT-system leg, and BoxOSQP run to convergence and OSQP's
    C solver find the same moves."""
    config, params, traj = run.config, run.params, run.trajectory
    s = config.mpc_settings
    limit = float(params.torque_limit)
    # Jitted once for the four states (called op by op, each call would trace and compile anew).
    condensed_qp = jax.jit(rhmpc.condensed_qp, static_argnums=9)
    solve_box_qp = jax.jit(rhmpc.solve_box_qp, static_argnums=(3, 4))
    for k in (0, 400, 1200, 1990):
        x = np.asarray([traj.theta[k, 0], traj.dtheta[k, 0]])
        plan = np.asarray(traj.tau[k]).reshape(1, 2).repeat(s.moves, axis=0) * np.array([[1.0], [0.9], [0.8]])
        tau_prev = np.asarray(traj.tau[max(k - 1, 0)])
        th, dth, fd = _references(k * config.dt + s.interval * np.arange(s.horizon + 1))
        P, p = condensed_qp(params.gains, params.nominal, jnp.asarray(x), jnp.asarray(plan), jnp.asarray(tau_prev),
                            jnp.asarray(th), jnp.asarray(dth), jnp.asarray(fd[:-1]), params.torque_limit, s)  # fmt: skip
        P_np, p_np = numpy_qp(_weights(params), x, plan, tau_prev, k * config.dt, limit, s.horizon, s.moves, s.interval)
        np.testing.assert_allclose(np.asarray(P), P_np, rtol=1e-6, atol=1e-8 * np.abs(P_np).max())
        np.testing.assert_allclose(np.asarray(p), p_np, rtol=1e-6, atol=1e-8 * np.abs(p_np).max())
        exact = osqp_box(P_np, p_np)
        converged = solve_box_qp(P, p, rhmpc.cold_start(s.moves, P.dtype), 4000)
        np.testing.assert_allclose(np.asarray(converged.u), exact, atol=1e-6)


def test_the_closed_loop_agrees_with_numpy_and_osqp(run):
    """Over 2 s (200 QPs) the legjax loop, with its warm-started 25-iteration budget, follows the
    NumPy loop whose every QP OSQP solves to 1e-10."""
    config, params, traj = run.config, run.params, run.trajectory
    s = config.mpc_settings
    d = np.asarray(traj.d)
    theta1, tau = numpy_closed_loop(
        _weights(params), d, config.dt, float(params.torque_limit), s.horizon, s.moves, config.mpc_steps
    )
    np.testing.assert_allclose(np.asarray(traj.theta[:, 0]), theta1, atol=2e-4)
    np.testing.assert_allclose(np.asarray(traj.tau), tau, atol=0.5)  # N·m, of moves up to 200
    assert np.max(np.abs(np.asarray(traj.theta[-500:, 0]) - np.asarray(traj.theta_ref[-500:, 0]))) < 0.02  # it tracks


@pytest.mark.parametrize("disturbance", legjax.DISTURBANCES)
def test_torques_stay_inside_the_limit_by_construction(disturbance):
    """Aggressive weights drive the moves onto the bounds; commanded = applied, never beyond ±150."""
    gains = {"q_theta": 1e7, "q_dtheta": 1.0, "q_f": 1.0, "r_dtau": 1e-3}
    # T = 3 s: the rollouts test_golden.py compiles (gains and the limit are traced leaves).
    run = legjax.run("rhmpc", disturbance=disturbance, T=3.0, seed=1, gains=gains, saturation=150.0)
    tau = np.asarray(run.trajectory.tau)
    assert np.max(np.abs(tau)) <= 150.0
    assert np.max(np.abs(tau)) > 149.0  # the bound is reached: the test exercises it
    np.testing.assert_array_equal(tau, np.asarray(run.trajectory.tau_applied))
    assert not bool(run.trajectory.diverged)


def test_the_rollout_gradient_through_the_qps_is_finite_across_the_singularity_and_matches_differences():
    """d ISE θ1 / d(log weights) through 460 warm-started QPs (jaxopt's implicit differentiation),
    over the first crossing of sin θ1 = 0, against central differences of the same rollout. (The
    implicit gradient is that of the exact QP solutions: it matches the rollout's own derivative
    as far as the fixed budget solves them.)"""
    config, params = legjax.configure("rhmpc", disturbance="uniform", T=4.6)
    key = jax.random.PRNGKey(0)

    def metrics(log_w):
        p = params._replace(gains=rhmpc.RHMPCGains(*jnp.exp(log_w), k_d=params.gains.k_d))
        return legjax.compute_metrics(legjax.rollout(config, p, key), config.dt)

    # Each jitted whole: one program for the gradient (forward and backward passes together, not
    # two compiled apart), one for the metrics, which give the crossing and every central difference.
    evaluate = jax.jit(metrics)

    def ise(log_w):
        return float(evaluate(log_w)["ise_theta1"])

    log_w = jnp.log(jnp.stack(_weights(params)))
    g = np.asarray(jax.jit(jax.grad(lambda log_w: metrics(log_w)["ise_theta1"]))(log_w))
    assert float(evaluate(log_w)["masked_fraction"]) > 0  # it does cross sin θ1 = 0
    assert np.all(np.isfinite(g)) and np.all(g != 0.0)
    h = 1e-4
    for i, name in enumerate(WEIGHTS):
        e = np.zeros(4)
        e[i] = h
        fd = (ise(log_w + e) - ise(log_w - e)) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=2e-3, atol=1e-7, err_msg=name)


@pytest.mark.parametrize(
    "options,message",
    [({"mpc_horizon": 0}, "mpc_horizon=0 must be a positive integer"),
     ({"mpc_interval": 0.0025}, "must be a whole number (≥ 1) of steps"),
     ({"mpc_moves": 11}, "must not exceed mpc_horizon"),
     ({"saturation": False}, "saturation=False does not apply to scheme 'rhmpc'"),
     ({"gains": {"q_theta": 1e4, "q_dtheta": 10.0, "q_f": -1.0, "r_dtau": 1.0}}, "gain q_f=-1.0 must be > 0")],
)  # fmt: skip
def test_bad_options_are_refused_naming_the_value(options, message):
    with pytest.raises(ValueError, match=None) as err:
        legjax.configure("rhmpc", **options) if "gains" not in options else legjax.run("rhmpc", T=0.1, **options)
    assert message in str(err.value)


def test_the_horizon_options_apply_only_to_rhmpc():
    with pytest.raises(ValueError, match="mpc_horizon=5 applies only to scheme 'rhmpc'"):
        legjax.Config("smc", mpc_horizon=5)


def _load_step_error(offset_free: bool):
    """θ1d − θ1 under a constant load of (20, −15) N·m from t = 3 s, no other disturbance."""
    config, params = legjax.configure("rhmpc", T=8.0, disturbance="none", load_step=True, mpc_offset_free=offset_free)
    load = params.disturbance._replace(load=jnp.asarray([20.0, -15.0]), load_time=jnp.asarray(3.0))
    traj = legjax.rollout(config, params._replace(disturbance=load), jax.random.PRNGKey(0))
    assert not bool(traj.diverged)
    return np.asarray(traj.t), np.asarray(traj.theta_ref)[:, 0] - np.asarray(traj.theta)[:, 0]


def test_offset_free_rhmpc_leaves_no_steady_error_under_a_constant_load():
    """Without the disturbance estimate a constant load leaves a steady θ1 offset (the QP's model
    does not know it); with it (Config.mpc_offset_free, k_d = 0.5) the estimate takes the load's
    accelerating part and the offset decays (at the hand-set weights, slowly: 1 % of it is left
    3 s after the load). Before the load the two loops are the same: the
    estimate only sees the model's own one-interval prediction error."""
    t, plain = _load_step_error(False)
    _, free = _load_step_error(True)
    before, settled = (t >= 1.0) & (t < 3.0), t >= 6.0
    assert abs(plain[settled].mean()) > 0.1  # the offset the load leaves (0.18 rad at the hand-set weights)
    assert abs(free[settled].mean()) < 0.05 * abs(plain[settled].mean())  # 0.0021 measured
    np.testing.assert_allclose(free[before], plain[before], atol=1e-6)


def test_the_first_plan_has_no_estimate_and_a_full_correction_matches_the_prediction():
    """At k = 0 no interval has ended: the offset-free loop's first plan is the plain one's (the
    same torque over the first interval). And the correction: a leg driven over one interval by
    τ + d, d a constant load the model does not know, ends at a velocity that the model, corrected
    with k_d = 1 from d̂ = 0, predicts again (to the second order of the RK4 step in d)."""
    plain_config = legjax.Config("rhmpc", T=0.05, disturbance="none")
    free_config = legjax.Config("rhmpc", T=0.05, disturbance="none", mpc_offset_free=True)
    params = legjax.default_params(plain_config)
    first = [np.asarray(legjax.rollout(c, params, jax.random.PRNGKey(0)).tau_applied)[:10] for c in (plain_config, free_config)]
    np.testing.assert_array_equal(first[0], first[1])
    interval = plain_config.mpc_settings.interval
    x0, tau, d = jnp.asarray([1.2, 0.3]), jnp.asarray([40.0, -10.0]), jnp.asarray([15.0, -20.0])
    measured = rhmpc._predict(params.nominal, x0, tau + d, interval)
    warm = rhmpc.cold_start(3, jnp.float64, (x0[0], x0[1]))
    full = rhmpc.corrected_disturbance(params.gains._replace(k_d=jnp.asarray(1.0)), params.nominal, measured, warm, tau, interval)
    before = abs(float(measured[1] - rhmpc._predict(params.nominal, x0, tau, interval)[1]))
    after = abs(float(measured[1] - rhmpc._predict(params.nominal, x0, tau + full, interval)[1]))
    assert before > 0.1 and after < 0.005 * before  # 0.31 → 4.9e-4 rad/s measured: what is left is second order in d
    half = rhmpc.corrected_disturbance(params.gains._replace(k_d=jnp.asarray(0.5)), params.nominal, measured, warm, tau, interval)
    np.testing.assert_allclose(np.asarray(half), 0.5 * np.asarray(full), rtol=1e-12)  # k_d scales the correction


def test_offset_free_is_refused_for_other_schemes_and_k_d_outside_its_range():
    with pytest.raises(InputError, match="mpc_offset_free=True applies only to scheme 'rhmpc'"):
        legjax.Config("smc", mpc_offset_free=True)
    gains = {**legjax.gains_to_dict(legjax.table2_gains("rhmpc")), "k_d": 0.0}
    with pytest.raises(InputError, match=r"gain k_d=0.0 must be in \(0, 1\]"):
        legjax.configure("rhmpc", gains=gains, mpc_offset_free=True)
