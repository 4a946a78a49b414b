"""Nth-order linear active disturbance rejection control, Eqs. (23)-(27).

The plant seen by the LADRC is z^(N) = Γ + b0 u (Eq. 23), where z is the measured hip angle and u
the position command handed to the SMC inner loop (Eqs. 28, 31). The linear extended-state
observer (LESO, Eq. 24) estimates ẑ = (z, ż, …, z^(N−1), Γ).
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax.controllers.smc import SMCGains
from legjax.discretize import discretize


class LADRCGains(NamedTuple):
    """Bandwidths ω_o, ω_c (rad/s), input gain b0 and the LESO's initial state z0 (N+1,)."""

    omega_o: jax.Array
    omega_c: jax.Array
    b0: jax.Array
    z0: jax.Array


class LADRCSMCGains(NamedTuple):
    """The cascade's gains: the LADRC outer loop and the SMC inner loop (Table 2, rows 3-4).

    k_ff ∈ [0, 1] is legjax's addition: the SMC follows the LADRC's command θ1d* with
    θ̇1d* = k_ff θ̇1d and θ̈1d* = k_ff θ̈1d, the outer reference's derivatives as feedforward.
    k_ff = 0 is the paper's set-point mode (Table 2), k_ff = 1 full feedforward
    (docs/model.md).

    k_rf ∈ [0, 1], legjax's addition: the LADRC's control law in its tracking form, with the
    reference's derivatives θ1d^(i) fed forward (`ladrc_control`). k_rf = 0 is Eq. (27), whose
    reference path is the lowpass ω_c^N/(s + ω_c)^N; k_rf = 1 tracks θ1d without that lag.

    k_pv ∈ [0, 1], legjax's addition for the Smith predictor (`sp` only; 0 elsewhere): the
    predictor's undelayed output is ŷ = S'(θ̂1) + k_pv·(θ̂1 − S'(θ̂1)). k_pv = 0 is Eq. (30), which
    feeds the LESO the *sensed* angle and so makes the sensor's phase lag part of what the loop
    tracks; k_pv = 1 feeds it the process variable θ̂1 itself (docs/model.md)."""

    omega_o: jax.Array
    omega_c: jax.Array
    b0: jax.Array
    z0: jax.Array
    Kp: jax.Array
    Kf: jax.Array
    Delta: jax.Array
    k_ff: jax.Array = 0.0
    k_pv: jax.Array = 0.0
    Ki: jax.Array = 0.0  # the SMC's integral force gain (1/s; legjax.controllers.smc); 0: Eq. (19)
    Tf: jax.Array = 0.0  # the filtered Smith predictor's time constant (s; Config.smith_filter); 0: no filter
    k_rf: jax.Array = 0.0  # the LADRC's reference feedforward (ladrc_control); 0: Eq. (27)

    @property
    def ladrc(self) -> LADRCGains:  # k_rf goes to ladrc_control on its own
        return LADRCGains(self.omega_o, self.omega_c, self.b0, self.z0)

    @property
    def smc(self) -> SMCGains:
        return SMCGains(self.Kp, self.Kf, self.Delta, self.Ki)


def table2_ladrc_smc(order: int) -> LADRCSMCGains:
    """Table 2 row 3 (N = 2) or row 4 (N = 4); other orders start the LESO at zero."""
    if order == 2:
        omega_o, omega_c, b0, z0 = 15.0, 21.0, 1.04, [1.5, -6.5, -15.0]
    elif order == 4:
        omega_o, omega_c, b0, z0 = 5.0, 10.0, 100.0, [0.0, 0.0, 1.0, 1.0, 1.0]
    else:
        omega_o, omega_c, b0, z0 = 5.0, 10.0, 100.0, [0.0] * (order + 1)
    a = jnp.asarray
    return LADRCSMCGains(a(omega_o), a(omega_c), a(b0), a(z0), a([5.0, 2.0]), a(140.0), a(0.3), a(0.0), a(0.0), a(0.0), a(0.0), a(0.0))


def observer_gains(omega_o: jax.Array, order: int) -> jax.Array:
    """β_o(i) = C(N+1, i) ω_o^i, i = 1 … N+1 (Eq. 25): the LESO poles all sit at −ω_o."""
    return jnp.stack([math.comb(order + 1, i) * omega_o ** float(i) for i in range(1, order + 2)])


def controller_gains(omega_c: jax.Array, order: int) -> jax.Array:
    """β_c(i) = C(N, N+1−i) ω_c^(N+1−i) for i = 1 … N (Eq. 26), and β_c(N+1) = 1.

    The first N are the coefficients of (s + ω_c)^N from the constant term up; the last one
    cancels the estimated total disturbance ẑ_{N+1}.
    """
    coeffs = [math.comb(order, order + 1 - i) * omega_c ** float(order + 1 - i) for i in range(1, order + 1)]
    return jnp.stack(coeffs + [jnp.ones_like(omega_c)])


def leso_matrices(gains: LADRCGains, order: int) -> tuple[jax.Array, jax.Array]:
    """Continuous LESO of Eq. (24) as ẑ' = A_E ẑ + B_E [u, y], with A_E = A − E e1ᵀ, B_E = [B, E]."""
    n = order + 1
    dtype = gains.b0.dtype
    A = jnp.eye(n, k=1, dtype=dtype)
    E = observer_gains(gains.omega_o, order)
    A_E = A - E[:, None] * jnp.eye(1, n, dtype=dtype)
    B = jnp.zeros(n, dtype=dtype).at[order - 1].set(gains.b0)
    return A_E, jnp.stack([B, E], axis=1)


class DiscreteLESO(NamedTuple):
    phi: jax.Array  # (N+1, N+1)
    gamma_u: jax.Array  # (N+1,)
    gamma_y: jax.Array  # (N+1,)


def leso_discrete(gains: LADRCGains, order: int, dt: float, method: str) -> DiscreteLESO:
    """The LESO updated once per step with u and the measurement y held (``zoh`` exact, or ``euler``)."""
    phi, gamma = discretize(*leso_matrices(gains, order), dt, method)
    return DiscreteLESO(phi, gamma[:, 0], gamma[:, 1])


def leso_update(leso: DiscreteLESO, z, u: jax.Array, y: jax.Array) -> tuple:
    """ẑ_{k+1} = Φ ẑ_k + Γ_u u + Γ_y y, component by component (z a sequence of N+1 scalars)."""
    n = len(z)
    return tuple(_row_dot(leso.phi[i], z, n) + leso.gamma_u[i] * u + leso.gamma_y[i] * y for i in range(n))


def ladrc_control(gains: LADRCGains, beta_c, z, r: jax.Array, feedforward=()) -> jax.Array:
    """Eq. (27): u = −(1/b0)(β_c(1)(ẑ1 − r) + Σ_{i≥2} β_c(i) ẑ_i), r the reference θ1d (rad).

    feedforward: (), or the N weighted reference derivatives k_rf·(r', …, r^(N)). With them the law
    is the tracking form u = −(1/b0)(Σ_{i≤N} β_c(i)(ẑ_i − k_rf r^(i−1)) + ẑ_{N+1} − k_rf r^(N)): on
    the LESO's model z^(N) = Γ + b0 u with Γ estimated, the error e = z − r then obeys
    (s + ω_c)^N e = 0 when k_rf = 1, where Eq. (27) makes z follow r through ω_c^N/(s + ω_c)^N.
    """
    n = len(z)
    if feedforward:
        z = (z[0],) + tuple(zi - ri for zi, ri in zip(z[1:], feedforward))
    rest = beta_c[1] * z[1]
    for i in range(2, n):
        rest = rest + beta_c[i] * z[i]
    return -(beta_c[0] * (z[0] - r) + rest) / gains.b0


def _row_dot(row, z, n: int) -> jax.Array:
    out = row[0] * z[0]
    for j in range(1, n):
        out = out + row[j] * z[j]
    return out
