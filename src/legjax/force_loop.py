"""The algebraic force loop of MODEL.md §2, solved exactly.

Every controller commands a torque that is affine in the measured contact force,
τ_cmd(f) = τ_a + τ_b f (the SMC's Jᵀ f† term of Eq. (19) gives τ_b = −K_f Jᵀ; MPC has τ_b = 0),
while the plant's force of Eqs. (8)-(10) is affine in the applied torque. With ideal force sensing
both hold at the same instant, so f is the fixed point of f = F(clip(τ_cmd(f))). Without saturation
it is one linear equation (for the SMC, f = f_d + f0 / (1 + K_f)); with saturation the map is
piecewise linear and the fixed point is found exactly by trying the nine patterns
(each joint free, clipped at +limit or at −limit) and keeping the consistent one.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax.plant import L, ReducedTerms

# Each pattern σ: 0 free, +1 clipped at +limit, −1 clipped at −limit, per joint.
_PATTERNS = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
_DEN_EPS = 1e-12


class ForceLoopSolution(NamedTuple):
    f: jax.Array  # () contact force (N)
    tau_cmd: tuple  # (τ1, τ2) commanded torque τ_a + τ_b f (N·m)
    tau_applied: tuple  # (τ1, τ2) reaching the joints after saturation (N·m)


def _safe_divide(num: jax.Array, den: jax.Array) -> jax.Array:
    """num / den with den pushed away from zero, keeping its sign; finite value and gradient."""
    small = jnp.abs(den) < _DEN_EPS
    return num / jnp.where(small, jnp.where(den < 0, -_DEN_EPS, _DEN_EPS), den)


def force_row(terms: ReducedTerms) -> tuple[tuple, jax.Array]:
    """(n, J Jᵀ) with n = J P, P = I − M L Lᵀ / M_L, so that (J Jᵀ) f = n·(τ + d − C L θ̇1 − G)
    (Eqs. 5, 8): how a torque on the leg becomes contact force. Shared by the plant's force loop,
    the SMC's decoupling (`controllers.smc.motion_force`) and the force floor."""
    jml = (terms.J[0] * terms.ML[0] + terms.J[1] * terms.ML[1]) / terms.M_L
    return tuple(terms.J[j] - jml * L[j] for j in range(2)), terms.J[0] * terms.J[0] + terms.J[1] * terms.J[1]


def _force_equation(terms: ReducedTerms, dtheta1: jax.Array, d) -> tuple:
    """(n, J Jᵀ, load) of (J Jᵀ) f = n·(τ + load), load = d − C L θ̇1 − G (Eqs. 5, 8)."""
    n, jjt = force_row(terms)
    return n, jjt, tuple(d[j] - terms.CL[j] * dtheta1 - terms.G[j] for j in range(2))


def solve_force_loop(
    terms: ReducedTerms,
    dtheta1: jax.Array,
    tau_a,
    tau_b,
    d,
    torque_limit: jax.Array,
    saturate: bool,
) -> ForceLoopSolution:
    """Contact force and torques when the controller feeds back the force it causes (MODEL.md §2).

    Args:
      terms: the plant's (true) model terms at the current state.
      dtheta1: θ̇1 (rad/s).
      tau_a, tau_b: pairs; the commanded torque is τ_a + τ_b f (N·m, N·m/N).
      d: pair, the disturbance torque (N·m).
      torque_limit: motor limit (N·m); used only when `saturate`.
      saturate: static; clip each commanded joint torque to ±torque_limit.

    With several consistent patterns (the clipped map need not be monotone) the one whose force is
    closest to the unsaturated solution is taken; docs/model.md records this choice. The nine
    patterns are unrolled and the choice made by comparisons, so that the step has no gather (whose
    transpose, a scatter, would keep XLA:CPU from compiling the backward loop as one function).
    """
    n, jjt, load = _force_equation(terms, dtheta1, d)
    n_load = n[0] * load[0] + n[1] * load[1]
    f_free = _safe_divide(n[0] * (tau_a[0] + load[0]) + n[1] * (tau_a[1] + load[1]), jjt - (n[0] * tau_b[0] + n[1] * tau_b[1]))
    if not saturate:
        tau = tuple(tau_a[j] + tau_b[j] * f_free for j in range(2))
        return ForceLoopSolution(f_free, tau, tau)

    # The nine patterns side by side (arrays of 9): σ_j = 0 free, ±1 clipped at ±limit.
    sigma = jnp.asarray(_PATTERNS, dtype=n_load.dtype)
    free = 1.0 - jnp.abs(sigma)
    num = n_load + sum(free[:, j] * n[j] * tau_a[j] for j in range(2)) + torque_limit * sum((1.0 - free[:, j]) * n[j] * sigma[:, j] for j in range(2))
    den = jjt - sum(free[:, j] * n[j] * tau_b[j] for j in range(2))
    f = _safe_divide(num, den)
    tau = [tau_a[j] + tau_b[j] * f for j in range(2)]
    violation = sum(
        free[:, j] * jnp.maximum(jnp.abs(tau[j]) - torque_limit, 0.0) + (1.0 - free[:, j]) * jnp.maximum(torque_limit - sigma[:, j] * tau[j], 0.0)
        for j in range(2)
    )
    consistent = violation <= 1e-9 * (1.0 + torque_limit)
    # The consistent pattern closest to f_free; if round-off left none consistent, the least
    # violating one. Chosen as a one-hot mask of the first minimum (what argmin picks), so that the
    # step has no gather: its transpose, a scatter, would keep XLA:CPU from compiling the backward
    # loop as one function.
    key = jnp.where(jnp.any(consistent), jnp.where(consistent, jnp.abs(f - f_free), jnp.inf), violation)
    hit = key == jnp.min(key)
    first = hit & (jnp.cumsum(hit.astype(jnp.int32)) == 1)
    f_best = jnp.sum(jnp.where(first, f, 0.0))
    sigma_best = [jnp.sum(jnp.where(first, sigma[:, j], 0.0)) for j in range(2)]
    tau = tuple(tau_a[j] + tau_b[j] * f_best for j in range(2))
    tau_applied = tuple(jnp.where(sigma_best[j] == 0.0, tau[j], sigma_best[j] * torque_limit) for j in range(2))
    return ForceLoopSolution(f_best, tau, tau_applied)


def sampled_force_loop(
    terms: ReducedTerms,
    dtheta1: jax.Array,
    tau_a,
    tau_b,
    d,
    torque_limit: jax.Array,
    saturate: bool,
    f_measured: jax.Array,
    scale: bool = False,
) -> ForceLoopSolution:
    """The loop with a sampled force sensor: the controller feeds back `f_measured` (a value of an
    earlier step), so the command τ_a + τ_b f_measured is explicit and the force it causes follows
    from Eqs. (8)-(10) directly, with no algebraic loop (docs/model.md, 'Force sensing').

    scale (Config.command_scaling, with saturate): the controller sends its command scaled by
    s = min(1, τ_max / max_j |τ_j|), keeping its direction, so that the motors' clip of each joint
    on its own never acts. The returned `tau` is the command before the scaling (the control
    law's demand, which the torque metrics report)."""
    n, jjt, load = _force_equation(terms, dtheta1, d)
    tau = tuple(tau_a[j] + tau_b[j] * f_measured for j in range(2))
    if saturate and scale:
        s = jnp.minimum(1.0, torque_limit / jnp.maximum(jnp.maximum(jnp.abs(tau[0]), jnp.abs(tau[1])), torque_limit))
        sent = tuple(s * tau[j] for j in range(2))
    else:
        sent = tau
    applied = tuple(jnp.clip(sent[j], -torque_limit, torque_limit) for j in range(2)) if saturate else tau
    f = _safe_divide(n[0] * (applied[0] + load[0]) + n[1] * (applied[1] + load[1]), jjt)
    return ForceLoopSolution(f, tau, applied)


# The share of sampled_kf_limit a K_f is held to where it is chosen rather than given: the tuner's
# upper bound, and Table 2's K_f in the figure's and the evaluation's baselines.
KF_MARGIN = 0.9


def sampled_kf_limit(config, params) -> float | None:
    """(1 + a)/(1 − a), the proportional force loop's stability limit on K_f under a sampled force
    sensor, a = exp(−ω_f·dt) for 'lowpass' and 0 for 'delay' (docs/model.md, 'Force sensing'), or
    None under ideal sensing, where the loop is algebraic and K_f free."""
    if config.force_sensor == "ideal":
        return None
    a = math.exp(-float(params.force_bandwidth) * config.dt) if config.force_sensor == "lowpass" else 0.0
    return (1.0 + a) / (1.0 - a)
