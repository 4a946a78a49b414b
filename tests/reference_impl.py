"""An independent plain-NumPy closed loop, written from ../shared/MODEL.md and the paper.

It shares no code with legjax and derives each piece another way, so that agreement means more
than re-running the same lines:
- accelerations and the contact force come from the full constrained (KKT) system
  [[M, Jᵀ], [J, 0]] [θ̈; f] = [τ + d − Cθ̇ − G; −J̇θ̇] (J̇θ̇ = 0 on the wall), not from Eq. (5);
- the SMC's force loop uses the paper's closed form f = f_d + f0 / (1 + K_f); with saturation the
  piecewise-linear fixed point is found from the breakpoints of the clipped map;
- LESO and controller gains come from np.poly of the repeated poles, delays from the whole history.
"""

import math

import numpy as np
from scipy.linalg import expm

P = np.array([2.35, 0.9, 1.0, 1.75, 1.0])
GRAV, LINK = 9.81, 1.0


def _leg_terms(th1: float, dth1: float, p=P, g=GRAV, l=LINK):
    """θ̇2 and M, C, G, J of Eq. (3) on the wall (θ2 = π − 2θ1), entry by entry in Python floats."""
    th2, dth2 = math.pi - 2.0 * th1, -2.0 * dth1
    p1, p2, p3, p4, p5 = np.asarray(p, float).tolist()
    c2, s2 = math.cos(th2), math.sin(th2)
    M = ((p1 + p2 + 2 * p3 * c2, p2 + p3 * c2), (p2 + p3 * c2, p2))
    C = ((-2 * p3 * dth2 * s2, -p3 * dth2 * s2), (p3 * dth1 * s2, 0.0))
    G = (p4 * g * math.cos(th1) + p5 * g * math.cos(th1 + th2), p5 * g * math.cos(th1 + th2))
    J = (-l * math.sin(th1) - l * math.sin(th1 + th2), -l * math.sin(th1 + th2))
    return th2, dth2, M, C, G, J


def leg_matrices(th1, dth1, p=P, g=GRAV, l=LINK):
    th2, dth2, M, C, G, J = _leg_terms(float(th1), float(dth1), p, g, l)
    return np.array([th1, th2]), np.array([dth1, dth2]), np.array(M), np.array(C), np.array(G), np.array(J)


def accel_and_force(x, tau_total, p=P):
    """θ̈1 and f from the KKT system of Eq. (3) with the wall constraint,
    [[M, Jᵀ], [J, 0]] [θ̈1, θ̈2, f] = [r, 0] with r = τ + d − Cθ̇ − G, solved by Cramer's rule in
    Python floats: the reference loop's hot path, a tenth of the time of building the matrices as
    arrays and calling np.linalg.solve."""
    dth1 = float(x[1])
    _, dth2, ((m11, m12), (_, m22)), C, G, (j1, j2) = _leg_terms(float(x[0]), dth1, p)
    tau1, tau2 = np.asarray(tau_total, float).tolist()  # the two joints' τ + d
    r1 = tau1 - (C[0][0] * dth1 + C[0][1] * dth2) - G[0]
    r2 = tau2 - (C[1][0] * dth1 + C[1][1] * dth2) - G[1]
    det = -m11 * j2 * j2 + 2 * m12 * j1 * j2 - m22 * j1 * j1
    ddth1 = (-r1 * j2 * j2 + j1 * j2 * r2) / det
    f = (-m11 * r2 * j2 + m12 * r2 * j1 + r1 * (m12 * j2 - m22 * j1)) / det
    return ddth1, f


def rk4(x, tau_total, dt, p=P):
    def deriv(s):
        return np.array([s[1], accel_and_force(s, tau_total, p)[0]])

    k1 = deriv(x)
    k2 = deriv(x + dt / 2 * k1)
    k3 = deriv(x + dt / 2 * k2)
    k4 = deriv(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def solve_loop(x, d, tau_a, tau_b, limit, saturate, f_closed_form, p_true=P):
    """Fixed point f = F(clip(τ_a + τ_b f)) with F the true leg's force for an applied torque."""

    def F(tau):
        return accel_and_force(x, tau + d, p_true)[1]

    def unsaturated_root():  # F(τ_a + τ_b f) − f is affine in f
        g0, g1 = F(tau_a) - 0.0, F(tau_a + tau_b) - 1.0
        return -g0 / (g1 - g0)

    f_free = f_closed_form() if f_closed_form is not None else unsaturated_root()
    if not saturate:
        return f_free, tau_a + tau_b * f_free, tau_a + tau_b * f_free

    def g(f):
        return F(np.clip(tau_a + tau_b * f, -limit, limit)) - f

    cuts = sorted((s * limit - tau_a[i]) / tau_b[i] for i in range(2) if tau_b[i] != 0.0 for s in (-1.0, 1.0))
    if not cuts:
        f = F(np.clip(tau_a, -limit, limit))
    else:
        points = [cuts[0] - 1e6] + cuts + [cuts[-1] + 1e6]
        values = [g(q) for q in points]
        roots = []
        for (q0, g0), (q1, g1) in zip(zip(points, values), zip(points[1:], values[1:])):
            if g0 == 0.0:
                roots.append(q0)
            elif g0 * g1 < 0.0:
                roots.append(q0 - g0 * (q1 - q0) / (g1 - g0))
        if values[-1] == 0.0:
            roots.append(points[-1])
        f = min(roots, key=lambda r: abs(r - f_free))
    tau = tau_a + tau_b * f
    return f, tau, np.clip(tau, -limit, limit)


def band_weight(J, band):
    """The smoothstep of |sin θ1| = |J_2| / l from band/2 to 3·band/2: 0 below, 1 above."""
    s = min(max((abs(J[1]) / LINK - 0.5 * band) / band, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def smc_torque_parts(x, ref_pos, ref_vel, ref_acc, f_d, Kp, Kf, Delta, p=P):
    """Eq. (19) split as τ = τ0 + Jᵀ f†(f); returns τ0, τ_a, τ_b."""
    th, dth, M, C, G, J = leg_matrices(x[0], x[1], p)
    e1, de1 = ref_pos - x[0], ref_vel - x[1]
    r1 = de1 + Delta * e1
    vel_r, acc_r = ref_vel + Delta * e1, ref_acc + Delta * de1
    tau0 = M @ np.array([acc_r, -2 * acc_r]) + C @ np.array([vel_r, -2 * vel_r]) + G + np.asarray(Kp) * np.array([r1, -2 * r1])
    return tau0, tau0 + J * (1 + Kf) * f_d, -Kf * J


def zoh(A, B, dt):
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, B
    e = expm(aug * dt)
    return e[:n, :n], e[:n, n:]


class History:
    """A whole-history delay: value(t_k − D) by linear interpolation, the signal's first value before t = 0."""

    def __init__(self):
        self.values = []

    def push_read(self, k, value, D, dt):
        self.values.append(value)
        s = D / dt
        n = math.floor(s)
        a = s - n
        v0 = self.values[max(k - n, 0)]
        v1 = self.values[max(k - n - 1, 0)]
        return (1 - a) * v0 + a * v1


def simulate(scheme, d_seq, dt=1e-3, gains=None, saturate=False, limit=200.0, delay=0.0, sensor=False,
             predictor="oracle", leso="zoh", order=None, p_true=P, control_delay=0.0, force_sensor="ideal",
             force_bandwidth=200.0, force_reference="direct", force_law="proportional", s_min=0.05, force_samples="all", command_scaling=False,
             force_decoupling=False):  # fmt: skip
    """Closed loop on t_k = k·dt for len(d_seq) samples; returns a dict of arrays.

    force_sensor 'delay' or 'lowpass': the controller feeds back f_m, the sensor's output, which
    starts at f_d(0) and after each step becomes a·f_m + (1 − a)·f of that step's force, a = 0 for
    'delay' and exp(−ω_f·dt) for 'lowpass'; the command is then explicit and the force it causes
    is the leg's (no algebraic loop). force_reference 'matched': the feedback K_f (f̄_d − f_m) compares
    f_m with f̄_d, f_d put through the same recursion (from f_d(0)); the feedforward stays f_d.
    force_law 'integral' (smc with a sampled sensor only): f† = f_d + w·[K_f (f_c − f_m) + K_i ξ],
    ξ⁺ = ξ + dt·w·(f_c − f_m), ξ(0) = 0, f_c the compared reference (f_d or f̄_d) and w the
    smoothstep of |sin θ1| over [s_min/2, 3 s_min/2]. force_samples 'regular' (integral law only):
    the controller feeds back its copy c of the reading, in which the force of each step is weighed
    by v, the smoothstep over [s_min/4, 3 s_min/4], and its share 1 − v replaced by f_d:
    c⁺ = a·c + v·(f_m⁺ − a·f_m) + (1 − v)(1 − a)·f_d, c(0) = f_m(0). command_scaling (a sampled
    sensor, saturate): the command is multiplied by min(1, limit / max_j |τ_j|) before the clip.
    force_decoupling (the SMC schemes, and the model predictor's SMC): f† gives up w·f_0, f_0 the
    force that τ0 alone causes on the leg (the KKT solution of `accel_and_force` for τ = τ0, d = 0)
    and w the integral law's weight."""
    n = len(d_seq)
    x = np.array([1.5, 0.0])
    f_m = 50.0  # f_d(0)
    f_bar = 50.0  # the sensor's model of f_d, from the same f_d(0)
    xi = 0.0  # the integral force law's ∫ w·(f_c − f_m) dt
    copy = f_m  # force_samples 'regular': the reading with the samples near sin θ1 = 0 replaced
    if force_law == "integral" and (scheme != "smc" or force_sensor == "ideal"):
        raise NotImplementedError("the reference's integral force law is smc's under a sampled force sensor")
    if force_samples == "regular" and force_law != "integral":
        raise NotImplementedError("the reference's force samples 'regular' are the integral law's")
    if force_decoupling and scheme == "mpc":
        raise NotImplementedError("the reference's force decoupling is the SMC's")

    def released(x_c, tau0_c):  # force_decoupling: w times the force τ0 alone causes on the model leg
        J_c = leg_matrices(x_c[0], x_c[1])[5]
        return J_c, band_weight(J_c, s_min) * accel_and_force(x_c, tau0_c)[1]
    a_f = 0.0 if force_sensor == "delay" else math.exp(-force_bandwidth * dt)
    c = np.array([5.0, 1.0, 3.0, 5.0])
    out = {key: [] for key in ("theta1", "dtheta1", "f", "tau", "tau_applied", "measurement")}
    ladrc = scheme in ("ladrc", "ladrc4", "sp")
    if ladrc:
        N = order
        wo, wc, b0, z = gains["omega_o"], gains["omega_c"], gains["b0"], np.array(gains["z0"], float)
        E = np.poly(-wo * np.ones(N + 1))[1:]  # (s + ω_o)^(N+1) = s^(N+1) + β1 s^N + …
        pc = np.poly(-wc * np.ones(N))  # (s + ω_c)^N, highest power first
        beta_c = np.concatenate([pc[::-1][:N], [1.0]])
        A = np.diag(np.ones(N), 1)
        Bu = np.zeros(N + 1)
        Bu[N - 1] = b0
        A_E = A - np.outer(E, np.eye(N + 1)[0])
        if leso == "zoh":
            phi, gam = zoh(A_E, np.stack([Bu, E], axis=1), dt)
        else:
            phi, gam = np.eye(N + 1) + dt * A_E, dt * np.stack([Bu, E], axis=1)
        As = np.array([[0.0, 1.0], [-c[3] / c[1], -c[2] / c[1]]])
        Bs = np.array([[0.0], [c[0] / c[1]]])
        phi_s, gam_s = zoh(As, Bs, dt)
        s_state = np.array([x[0], 0.0])
        p_state = np.array([x[0], 0.0])
        model_x = x.copy()
        sensor_hist, pred_hist, control_hist = History(), History(), History()
    for k in range(n):
        t = k * dt
        d = np.asarray(d_seq[k], float)
        th1d, dth1d, ddth1d, f_d = 0.5 + 0.8 * math.sin(t), 0.8 * math.cos(t), -0.8 * math.sin(t), 50 * math.cos(t)
        meas = x[0]
        if scheme == "mpc":
            th, dth, M, C, G, J = leg_matrices(x[0], x[1])
            v = gains["k3"] * np.array([th1d, math.pi - 2 * th1d]) - gains["k1"] * th - gains["k2"] * dth
            tau_a, tau_b, closed = M @ v + C @ dth + G + J * f_d, np.zeros(2), None
        else:
            if ladrc:
                sensed = s_state[0] if sensor else x[0]
                y = sensor_hist.push_read(k, sensed, delay, dt) if delay > 0 else sensed
                meas = y
                if scheme == "sp":
                    src = x[0] if predictor == "oracle" else model_x[0]
                    y_hat = p_state[0] if sensor else src
                    y_hat_del = pred_hist.push_read(k, y_hat, delay, dt) if delay > 0 else y_hat
                    meas = y_hat + (y - y_hat_del)
                    p_state = phi_s @ p_state + gam_s[:, 0] * src
                u = -(beta_c[0] * (z[0] - th1d) + beta_c[1:] @ z[1:]) / b0
                z = phi @ z + gam[:, 0] * u + gam[:, 1] * meas
                s_state = phi_s @ s_state + gam_s[:, 0] * x[0]
                u_applied = control_hist.push_read(k, u, control_delay, dt) if control_delay > 0 else u
                kff = gains.get("k_ff", 0.0)  # the SMC's feedforward of the outer reference's derivatives
                ref = (u_applied, kff * dth1d, kff * ddth1d)
                if scheme == "sp" and predictor == "model":
                    tau0m, tam, tbm = smc_torque_parts(model_x, *ref, f_d, gains["Kp"], gains["Kf"], gains["Delta"])
                    fm = lambda: f_d + accel_and_force(model_x, tau0m)[1] / (1 + gains["Kf"])  # noqa: E731
                    if force_decoupling:
                        J_m, released_m = released(model_x, tau0m)
                        tam, fm = tam - J_m * released_m, None
                    _, _, tau_m = solve_loop(model_x, np.zeros(2), tam, tbm, limit, saturate, fm)
                    model_x = rk4(model_x, tau_m, dt)
            else:
                ref = (th1d, dth1d, ddth1d)
            tau0, tau_a, tau_b = smc_torque_parts(x, *ref, f_d, gains["Kp"], gains["Kf"], gains["Delta"])
            xk = x.copy()
            closed = lambda: f_d + accel_and_force(xk, tau0 + d, p_true)[1] / (1 + gains["Kf"])  # noqa: E731
            if force_decoupling:  # the force τ0 causes on the model leg, weighed by the regular set's w
                J, release = released(x, tau0)
                tau_a = tau_a - J * release
                closed = None  # the loop's affine root, found by solve_loop
        if force_sensor == "ideal":
            f, tau, tau_app = solve_loop(x, d, tau_a, tau_b, limit, saturate, closed, p_true)
        else:
            compared = f_bar if force_reference == "matched" else f_d
            fed = f_m
            if force_law == "integral":  # τ = τ0 + J (f_d + w (K_f f_c + K_i ξ)) − w K_f J f_m
                J = leg_matrices(x[0], x[1])[5]
                w, v = band_weight(J, s_min), band_weight(J, 0.5 * s_min)
                fed = copy if force_samples == "regular" else f_m
                tau_a = tau0 + J * (f_d + w * (gains["Kf"] * compared + gains["Ki"] * xi) - (release if force_decoupling else 0.0))
                tau_b = -w * gains["Kf"] * J
                xi = xi + dt * w * (compared - fed)
            elif force_reference == "matched" and scheme != "mpc":  # τ_a = τ0 + J (f_d + K_f f̄_d) instead of τ0 + J (1 + K_f) f_d
                tau_a = tau_a + gains["Kf"] * leg_matrices(x[0], x[1])[5] * (f_bar - f_d)
            tau = tau_a + tau_b * fed
            sent = tau * min(1.0, limit / np.max(np.abs(tau))) if (saturate and command_scaling) else tau
            tau_app = np.clip(sent, -limit, limit) if saturate else tau
            f = accel_and_force(x, tau_app + d, p_true)[1]
            f_next = a_f * f_m + (1.0 - a_f) * f
            if force_samples == "regular":
                copy = a_f * copy + v * (f_next - a_f * f_m) + (1.0 - v) * (1.0 - a_f) * f_d
            f_m = f_next
            f_bar = a_f * f_bar + (1.0 - a_f) * f_d
        for key, value in (("theta1", x[0]), ("dtheta1", x[1]), ("f", f), ("tau", tau), ("tau_applied", tau_app), ("measurement", meas)):
            out[key].append(value)
        x = rk4(x, tau_app + d, dt, p_true)
    return {key: np.array(value) for key, value in out.items()}
