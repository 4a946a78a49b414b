"""Sliding-mode force/position control, Eqs. (18)-(19), with legjax's integral force action.

Eq. (19)'s force law f† = f_d + K_f (f_d − f) is proportional only. Under a real (sampled,
filtered) force sensor K_f is bounded near 10 (docs/model.md, "Force sensing"), which leaves a
model error in f of order 1/(1 + K_f). legjax's integral force law (Config.force_law = 'integral') adds the integral term of force
control and confines the feedback to where the force is observable:
f† = f_d + w(θ1)·[K_f (f_d − f_m) + K_i ξ], ξ̇ = w(θ1)·(f_d − f_m), with w the smooth regular-set
weight (MODEL.md §3). Near sin θ1 = 0 the measured force carries the rigid model's 1/sin θ1
spike, which a sampled sensor hands back a step late, when J has moved on: fed back there it
commanded torques of 10⁵ N·m (docs/model.md). K_i = 0 and w ≡ 1 is the paper's law.

Eq. (19)'s motion terms are not all free of force: K_p L r1 and C L (θ̇r − θ̇1) = C L r1 push
on the wall through the force row n of Eqs. (5), (8), so that at the start-up, with r1 large, the
force error is that push divided by 1 + K_f. With Config.force_decoupling the force command gives
it up, computed in the controller's model (`motion_force`): the dynamically consistent decoupling
of hybrid force/position control, exact for a nominal plant.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax.force_loop import force_row
from legjax.plant import L, ReducedTerms


class SMCGains(NamedTuple):
    """Table 2: K_p = diag(5, 2), K_f = 140, Δ = 0.3; K_i = 0 (legjax's integral force gain, 1/s)."""

    Kp: jax.Array  # (2,) diagonal of K_p (N·m·s/rad)
    Kf: jax.Array  # force feedback gain (1)
    Delta: jax.Array  # sliding-surface slope Δ (1/s)
    Ki: jax.Array = 0.0  # integral force gain (1/s); 0: Eq. (19)


def table2_smc() -> SMCGains:
    return SMCGains(jnp.asarray([5.0, 2.0]), jnp.asarray(140.0), jnp.asarray(0.3), jnp.asarray(0.0))


def sliding_surface(e1: jax.Array, de1: jax.Array, Delta: jax.Array) -> jax.Array:
    """r1 = ė1 + Δ e1, Eq. (18)."""
    return de1 + Delta * e1


def motion_force(gains: SMCGains, terms: ReducedTerms, r1: jax.Array, dtheta_r: jax.Array, w: jax.Array) -> jax.Array:
    """w·n·(K_p L r1 + C L (θ̇r − θ̇1)) / (J Jᵀ): the contact force that Eq. (19)'s motion terms cause
    in the controller's model (Config.force_decoupling). The plant's force is (J Jᵀ) f = n·(τ + load)
    with n = J (I − M L Lᵀ / LᵀML) (Eqs. 5, 8); of the motion terms, n·M L θ̈r = 0 and C L θ̇1 + G
    cancel the model's load, which leaves K_p L r1 and C L (θ̇r − θ̇1) = C L r1. n/(J Jᵀ) grows as
    1/sin θ1 near the singularity, where w (the regular-set weight) is 0 and the division is
    guarded; with s_min = 0, w ≡ 1 and J Jᵀ is floored at 1e-12 (finite, steep within |sin θ1| ≲ 1e-6)."""
    n, jjt = force_row(terms)
    dtheta1 = terms.dtheta[0]
    drive = tuple(gains.Kp[j] * L[j] * r1 + terms.CL[j] * (dtheta_r - dtheta1) for j in range(2))
    num = n[0] * drive[0] + n[1] * drive[1]
    return jnp.where(w > 0.0, w * num / jnp.where(w > 0.0, jnp.maximum(jjt, 1e-12), 1.0), 0.0)


def smc_torque(
    gains: SMCGains,
    terms: ReducedTerms,
    theta1_d: jax.Array,
    dtheta1_d: jax.Array,
    ddtheta1_d: jax.Array,
    f_d: jax.Array,
    force_integral: jax.Array | None = None,
    force_weight: jax.Array | None = None,
    f_compared: jax.Array | None = None,
    decoupling_weight: jax.Array | None = None,
) -> tuple[tuple, tuple]:
    """Eq. (19): τ = M L θ̈r + C L θ̇r + G + K_p L r1 + Jᵀ f†, f† = f_d + K_f (f_d − f) + K_i ξ.

    terms are the controller's nominal model at the measured (undelayed) joint state;
    force_integral is ξ = ∫ w·(f_d − f_m) dt (N·s) and force_weight the regular-set weight w of
    the integral law; None for the paper's law. f_compared is the reference the feedback K_f (· − f)
    compares the force with (Config.force_reference 'matched': f̄_d, f_d through the force sensor's
    model); None for f_d itself. The feedforward is f_d either way. decoupling_weight: the weight
    w with which f† gives up the force of the motion terms (`motion_force`, Config.force_decoupling);
    None for Eq. (19) as written. Returns the pairs
    (τ_a, τ_b) with τ_j = τ_a,j + τ_b,j f, so that the force loop can be solved exactly (MODEL.md §2).
    """
    dtheta1 = terms.dtheta[0]
    e1 = theta1_d - terms.theta[0]
    de1 = dtheta1_d - dtheta1
    r1 = sliding_surface(e1, de1, gains.Delta)
    dtheta_r = dtheta1_d + gains.Delta * e1
    ddtheta_r = ddtheta1_d + gains.Delta * de1
    # C_1(θ1, θ̇1) θ̇r of Eq. (19) is C(θ, θ̇) L θ̇r: the Coriolis matrix at the actual velocity.
    tau0 = [terms.ML[j] * ddtheta_r + terms.CL[j] * dtheta_r + terms.G[j] + gains.Kp[j] * L[j] * r1 for j in range(2)]
    # The release is applied in each branch, after f_ff, rather than once after both: w has three
    # uses here, and reverse mode sums their cotangents in the order of the uses (the tuner's
    # gradient, and its run, moved in the last bits when one return served both laws).
    if force_integral is not None:  # the integral law: f† = f_d + w·[K_f (f_d − f) + K_i ξ]
        w = 1.0 if force_weight is None else force_weight
        f_ff = f_d + w * (gains.Kf * (f_d if f_compared is None else f_compared) + gains.Ki * force_integral)
        if decoupling_weight is not None:
            f_ff = f_ff - motion_force(gains, terms, r1, dtheta_r, decoupling_weight)
        return tuple(tau0[j] + terms.J[j] * f_ff for j in range(2)), tuple(-(w * gains.Kf) * terms.J[j] for j in range(2))
    f_ff = (1.0 + gains.Kf) * f_d if f_compared is None else f_d + gains.Kf * f_compared
    if decoupling_weight is not None:
        f_ff = f_ff - motion_force(gains, terms, r1, dtheta_r, decoupling_weight)
    return tuple(tau0[j] + terms.J[j] * f_ff for j in range(2)), tuple(-gains.Kf * terms.J[j] for j in range(2))
