"""The same `smc` closed loop as a user would write it without legjax: a NumPy loop, SciPy's
`solve_ivp` per step, and a Numba-compiled scalar loop (single and `prange` batch).

Every peer runs legjax's `smc` problem exactly: Table 2 gains (or any), dt, RK4 of the reduced leg
with the applied torque and the disturbance held over the step, the force loop in its closed form
f = f_d + f0 / (1 + K_f) (MODEL.md §2), and the disturbance sequence d_k that legjax drew (so the
PRNG is not part of the race). `bench` checks that each peer's θ1 matches legjax's.
"""

import math

import numpy as np

try:
    import numba
except ImportError:  # the optional [bench] extra
    numba = None

P = (2.35, 0.9, 1.0, 1.75, 1.0)
GRAV, LINK, JJ_EPS = 9.81, 1.0, 1e-12


def _kernel(fn):
    """Numba-compile a scalar kernel when Numba is installed (lazily, at its first call)."""
    return numba.njit(fn) if numba is not None else fn


# --- scalar kernels: plain Python, Numba-compiled when available ---------------------------------


@_kernel
def _terms(th1, dth1, p1, p2, p3, p4, p5):
    """M L, C L (times θ̇1 gives C L θ̇1), G, J and M_L = LᵀML on the constraint, as scalars.

    Same arithmetic as legjax: on θ2 = π − 2θ1 every angle function follows from sin θ1, cos θ1.
    """
    c1, s1 = math.cos(th1), math.sin(th1)
    c2, s2 = s1 * s1 - c1 * c1, 2.0 * s1 * c1  # cos θ2 = −cos 2θ1, sin θ2 = sin 2θ1
    c12, s12 = -c1, s1  # θ1 + θ2 = π − θ1
    m11, m12, m22 = p1 + p2 + 2.0 * p3 * c2, p2 + p3 * c2, p2
    ml1, ml2 = m11 - 2.0 * m12, m12 - 2.0 * m22
    h = p3 * s2
    cl1 = 0.0  # row 1 of C·L: −2hθ̇2 + 2hθ̇2
    cl2 = h * dth1
    g1, g2 = p4 * GRAV * c1 + p5 * GRAV * c12, p5 * GRAV * c12
    j1, j2 = -LINK * s1 - LINK * s12, -LINK * s12
    return ml1, ml2, cl1, cl2, g1, g2, j1, j2, ml1 - 2.0 * ml2


@_kernel
def _accel(th1, dth1, u1, u2, p1, p2, p3, p4, p5):
    """θ̈1 of Eq. (5) under the joint torques u = τ + d."""
    ml1, ml2, cl1, cl2, g1, g2, j1, j2, m_l = _terms(th1, dth1, p1, p2, p3, p4, p5)
    return ((u1 - cl1 * dth1 - g1) - 2.0 * (u2 - cl2 * dth1 - g2)) / m_l


@_kernel
def _smc(t, th1, dth1, d1, d2, kp1, kp2, kf, delta, p1, p2, p3, p4, p5):
    """Eq. (19) with the exactly solved force loop: (τ1, τ2, f)."""
    s, c = math.sin(t), math.cos(t)
    th1d, dth1d, ddth1d, fd = 0.5 + 0.8 * s, 0.8 * c, -0.8 * s, 50.0 * c
    ml1, ml2, cl1, cl2, g1, g2, j1, j2, m_l = _terms(th1, dth1, p1, p2, p3, p4, p5)
    e1, de1 = th1d - th1, dth1d - dth1
    r1 = de1 + delta * e1
    vr, ar = dth1d + delta * e1, ddth1d + delta * de1
    tau01 = ml1 * ar + cl1 * vr + g1 + kp1 * r1
    tau02 = ml2 * ar + cl2 * vr + g2 - 2.0 * kp2 * r1
    # f0: the contact force that τ0 + d alone would produce (Eqs. 8-10).
    u1, u2 = tau01 + d1, tau02 + d2
    dd = ((u1 - cl1 * dth1 - g1) - 2.0 * (u2 - cl2 * dth1 - g2)) / m_l
    v1, v2 = u1 - ml1 * dd - cl1 * dth1 - g1, u2 - ml2 * dd - cl2 * dth1 - g2
    jj = j1 * j1 + j2 * j2
    f0 = (j1 * v1 + j2 * v2) / (jj if jj > JJ_EPS else JJ_EPS)
    f = fd + f0 / (1.0 + kf)
    dagger = fd + kf * (fd - f)
    return tau01 + j1 * dagger, tau02 + j2 * dagger, f


@_kernel
def _rk4(th1, dth1, u1, u2, dt, p1, p2, p3, p4, p5):
    a1 = _accel(th1, dth1, u1, u2, p1, p2, p3, p4, p5)
    a2 = _accel(th1 + 0.5 * dt * dth1, dth1 + 0.5 * dt * a1, u1, u2, p1, p2, p3, p4, p5)
    v2 = dth1 + 0.5 * dt * a1
    a3 = _accel(th1 + 0.5 * dt * v2, dth1 + 0.5 * dt * a2, u1, u2, p1, p2, p3, p4, p5)
    v3 = dth1 + 0.5 * dt * a2
    a4 = _accel(th1 + dt * v3, dth1 + dt * a3, u1, u2, p1, p2, p3, p4, p5)
    v4 = dth1 + dt * a3
    return th1 + dt / 6.0 * (dth1 + 2.0 * v2 + 2.0 * v3 + v4), dth1 + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


@_kernel
def _scalar_rollout(d, dt, x0, gains, p, theta1_out):
    """The whole rollout; θ1 of every sample into theta1_out; returns ISE θ1 (left rectangle)."""
    kp1, kp2, kf, delta = gains[0], gains[1], gains[2], gains[3]
    p1, p2, p3, p4, p5 = p[0], p[1], p[2], p[3], p[4]
    th1, dth1 = x0[0], x0[1]
    n = d.shape[0]
    ise = 0.0
    for k in range(n):
        t = k * dt
        theta1_out[k] = th1
        e = 0.5 + 0.8 * math.sin(t) - th1
        if k < n - 1:
            ise += e * e * dt
        tau1, tau2, f = _smc(t, th1, dth1, d[k, 0], d[k, 1], kp1, kp2, kf, delta, p1, p2, p3, p4, p5)
        th1, dth1 = _rk4(th1, dth1, tau1 + d[k, 0], tau2 + d[k, 1], dt, p1, p2, p3, p4, p5)
    return ise


# --- a plain NumPy loop, written the way the equations read -------------------------------------


def numpy_rollout(d: np.ndarray, dt: float, x0, gains, p=P) -> np.ndarray:
    """M, C, G, J as NumPy arrays each step, np.linalg for M_L; θ1 at every sample."""
    kp, kf, delta = np.array([gains[0], gains[1]]), gains[2], gains[3]
    p1, p2, p3, p4, p5 = p
    Lv = np.array([1.0, -2.0])

    def terms(x):
        th = np.array([x[0], math.pi - 2.0 * x[0]])
        dth = Lv * x[1]
        c2, s2 = np.cos(th[1]), np.sin(th[1])
        M = np.array([[p1 + p2 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2]])
        C = np.array([[-2 * p3 * dth[1] * s2, -p3 * dth[1] * s2], [p3 * dth[0] * s2, 0.0]])
        G = np.array([p4 * GRAV * np.cos(th[0]) + p5 * GRAV * np.cos(th.sum()), p5 * GRAV * np.cos(th.sum())])
        J = np.array([-LINK * np.sin(th[0]) - LINK * np.sin(th.sum()), -LINK * np.sin(th.sum())])
        return M @ Lv, C @ Lv, G, J, Lv @ M @ Lv

    def deriv(x, u):
        ML, CL, G, J, M_L = terms(x)
        return np.array([x[1], Lv @ (u - CL * x[1] - G) / M_L])

    x = np.array(x0, dtype=float)
    out = np.empty(d.shape[0])
    for k in range(d.shape[0]):
        t = k * dt
        out[k] = x[0]
        ML, CL, G, J, M_L = terms(x)
        e1, de1 = 0.5 + 0.8 * np.sin(t) - x[0], 0.8 * np.cos(t) - x[1]
        r1 = de1 + delta * e1
        tau0 = ML * (-0.8 * np.sin(t) + delta * de1) + CL * (0.8 * np.cos(t) + delta * e1) + G + kp * Lv * r1
        u = tau0 + d[k]
        v = u - ML * (Lv @ (u - CL * x[1] - G) / M_L) - CL * x[1] - G
        f_d = 50.0 * np.cos(t)
        f = f_d + (J @ v / max(J @ J, JJ_EPS)) / (1.0 + kf)
        u = tau0 + J * (f_d + kf * (f_d - f)) + d[k]
        k1 = deriv(x, u)
        k2 = deriv(x + 0.5 * dt * k1, u)
        k3 = deriv(x + 0.5 * dt * k2, u)
        k4 = deriv(x + dt * k3, u)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


# --- SciPy: solve_ivp over each step, the controller held in between ----------------------------


def solve_ivp_rollout(d: np.ndarray, dt: float, x0, gains, p=P, method: str = "RK45") -> np.ndarray:
    """One `solve_ivp` call per step with the torque held (how a sampled controller meets an ODE
    solver, and what python-control's input_output_response does with a held input); θ1 per sample.
    The right-hand side is the scalar kernel, Numba-compiled when Numba is installed."""
    from scipy.integrate import solve_ivp

    p = tuple(float(v) for v in p)
    kp1, kp2, kf, delta = (float(v) for v in gains)
    x = np.array(x0, dtype=float)
    out = np.empty(d.shape[0])
    for k in range(d.shape[0]):
        t = k * dt
        out[k] = x[0]
        tau1, tau2, _ = _smc(t, x[0], x[1], d[k, 0], d[k, 1], kp1, kp2, kf, delta, *p)
        u1, u2 = tau1 + d[k, 0], tau2 + d[k, 1]
        sol = solve_ivp(lambda _t, s: (s[1], _accel(s[0], s[1], u1, u2, *p)), (t, t + dt), x, method=method, max_step=dt)
        x = sol.y[:, -1]
    return out


# --- Numba ---------------------------------------------------------------------------------------


def numba_kernels():
    """(single, batch) Numba-compiled rollouts, or None when Numba is not installed.

    single(d[n, 2], dt, x0, gains, p, theta1_out[n]) -> ISE θ1;
    batch(d[B, n, 2], dt, x0, gains, p) -> ISE θ1[B], parallel over the rollouts with `prange`.
    """
    if numba is None:
        return None
    return _scalar_rollout, _batch


if numba is not None:

    @numba.njit(parallel=True)
    def _batch(d, dt, x0, gains, p):
        out = np.empty(d.shape[0])
        for b in numba.prange(d.shape[0]):
            out[b] = _scalar_rollout(d[b], dt, x0, gains, p, np.empty(d.shape[1]))
        return out
