"""The algebraic force loop of MODEL.md §2, solved exactly.

Every controller commands a torque that is affine in the measured contact force,
τ_cmd(f) = τ_a + τ_b f (the SMC's Jᵀ f† term of Eq. (19) gives τ_b = −K_f Jᵀ; MPC has τ_b = 0),
while the plant's force of Eqs. (8)-(10) is affine in the applied torque. With ideal force sensing
both hold at the same instant, so f is the fixed point of f = F(clip(τ_cmd(f))). Without saturation
it is one linear equation (for the SMC, f = f_d + f0 / (1 + K_f)); with saturation the map is
piecewise linear and the fixed point is found exactly by trying the nine patterns
(each joint free, clipped at +limit or at −limit) and keeping the consistent one.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax.linalg import vdot
from legjax.plant import L, ReducedTerms

# Each row is one saturation pattern σ: 0 free, +1 clipped at +limit, −1 clipped at −limit.
_PATTERNS = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
_DEN_EPS = 1e-12


class ForceLoopSolution(NamedTuple):
    f: jax.Array  # () contact force (N)
    tau_cmd: jax.Array  # (2,) commanded torque τ_a + τ_b f (N·m)
    tau_applied: jax.Array  # (2,) torque reaching the joints after saturation (N·m)


def _safe_divide(num: jax.Array, den: jax.Array) -> jax.Array:
    """num / den with den pushed away from zero, keeping its sign; finite value and gradient."""
    small = jnp.abs(den) < _DEN_EPS
    return num / jnp.where(small, jnp.where(den < 0, -_DEN_EPS, _DEN_EPS), den)


def _force_row(terms: ReducedTerms) -> jax.Array:
    """n = J P with P = I − M L Lᵀ / M_L, so that (J Jᵀ) f = n·(τ + d − C L θ̇1 − G) (Eqs. 5, 8)."""
    Lv = jnp.asarray(L, dtype=terms.M.dtype)
    return terms.J - vdot(terms.J, terms.ML) / terms.M_L * Lv


def solve_force_loop(
    terms: ReducedTerms,
    dtheta1: jax.Array,
    tau_a: jax.Array,
    tau_b: jax.Array,
    d: jax.Array,
    torque_limit: jax.Array,
    saturate: bool,
) -> ForceLoopSolution:
    """Contact force and torques when the controller feeds back the force it causes (MODEL.md §2).

    Args:
      terms: the plant's (true) model terms at the current state.
      dtheta1: θ̇1 (rad/s).
      tau_a, tau_b: (2,) the commanded torque is τ_a + τ_b f (N·m, N·m/N).
      d: (2,) disturbance torque (N·m).
      torque_limit: motor limit (N·m); used only when `saturate`.
      saturate: static; clip each commanded joint torque to ±torque_limit.

    With several consistent patterns (the clipped map need not be monotone) the one whose force is
    closest to the unsaturated solution is taken; docs/model.md records this choice.
    """
    n = _force_row(terms)
    jjt = vdot(terms.J, terms.J)
    load = d - terms.CL * dtheta1 - terms.G
    f_free = _safe_divide(vdot(n, tau_a + load), jjt - vdot(n, tau_b))
    if not saturate:
        tau = tau_a + tau_b * f_free
        return ForceLoopSolution(f_free, tau, tau)

    sigma = jnp.asarray(_PATTERNS, dtype=tau_a.dtype)  # (9, 2)
    free = 1.0 - jnp.abs(sigma)
    n_row = n[None, :]
    num = vdot(n, load) + jnp.sum(free * n_row * tau_a[None, :], axis=1) + torque_limit * jnp.sum((1.0 - free) * n_row * sigma, axis=1)
    den = jjt - jnp.sum(free * n_row * tau_b[None, :], axis=1)
    f = _safe_divide(num, den)  # (9,)
    tau_cmd = tau_a[None, :] + tau_b[None, :] * f[:, None]  # (9, 2)
    violation = jnp.sum(
        free * jnp.maximum(jnp.abs(tau_cmd) - torque_limit, 0.0)
        + (1.0 - free) * jnp.maximum(torque_limit - sigma * tau_cmd, 0.0),
        axis=1,
    )
    consistent = violation <= 1e-9 * (1.0 + torque_limit)
    score = jnp.where(consistent, jnp.abs(f - f_free), jnp.inf)
    # If round-off left no pattern consistent, take the least violating one.
    best = jnp.where(jnp.any(consistent), jnp.argmin(score), jnp.argmin(violation))
    f_best, free_best, sigma_best = f[best], free[best], sigma[best]
    tau = tau_a + tau_b * f_best
    tau_applied = free_best * tau + (1.0 - free_best) * sigma_best * torque_limit
    return ForceLoopSolution(f_best, tau, tau_applied)
