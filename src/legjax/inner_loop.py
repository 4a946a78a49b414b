"""The inner loop of every scheme (MODEL.md §2): the SMC (Eqs. 18-19, with the integral force law
and the reference modes) or the paper's MPC (Eqs. 13-17) or rhmpc's held move, affine in the
measured force, and the force loop closed through the leg: exactly solved for the ideal sensor,
or driven by the sampled force for the 'delay' and 'lowpass' sensors.
"""

import jax
import jax.numpy as jnp

from legjax.config import Config, Params
from legjax.controllers.mpc import mpc_torque
from legjax.controllers.rhmpc import plan_of
from legjax.controllers.smc import smc_torque
from legjax.force_loop import sampled_force_loop, solve_force_loop
from legjax.gains import LADRC_SCHEMES
from legjax.plant import reduced_terms
from legjax.regular_set import smoothstep_regular


def inner_reference(config: Config, params: Params, ref, u):
    """θ1d*, θ̇1d*, θ̈1d* handed to the SMC (Eq. 28/31)."""
    if config.scheme not in LADRC_SCHEMES:
        return ref.theta1, ref.dtheta1, ref.ddtheta1
    if config.smc_reference == "feedforward":
        return u, ref.dtheta1, ref.ddtheta1
    k_ff = params.gains.k_ff  # 0 (Table 2): the paper's set-point mode
    return u, k_ff * ref.dtheta1, k_ff * ref.ddtheta1


def has_force_integral(config: Config) -> bool:
    return config.force_law == "integral"


def inner_loop(config: Config, params: Params, plant, x, ref, u, d, f_measured=(), mpc=(), *, x_measured=None,
                force_noise=None, force_integral=(), f_compared=None):  # fmt: skip
    """SMC or MPC torque on the leg `plant` at state x, and the exactly solved force loop (or, with
    a sampled force sensor, the force the command causes). rhmpc applies the torque it holds.

    x_measured: the state the controller sees (default x); force_noise: the force sensor's noise
    added to the force fed back; force_integral: (ξ,) of the SMC's integral force law, or ();
    f_compared: f̄_d, the force reference the SMC's feedback compares f_m with
    (Config.force_reference 'matched'), or None for f_d itself.
    Returns (force-loop solution, force fed back, the controller's model terms).
    """
    x_measured = x if x_measured is None else x_measured
    terms = reduced_terms(params.nominal, x_measured)
    if config.scheme == "rhmpc":
        plan = plan_of(mpc, params.torque_limit)
        tau_a, tau_b = (plan[0, 0], plan[0, 1]), (jnp.zeros_like(x[0]), jnp.zeros_like(x[0]))
    elif config.scheme == "mpc":
        tau_a, tau_b = mpc_torque(params.gains, terms, (ref.theta[0], ref.theta[1]), ref.f)
    else:
        gains = params.gains if config.scheme == "smc" else params.gains.smc
        w = force_weight(config, params, terms) if force_integral or config.force_decoupling else None
        xi = force_integral[0] if force_integral else None
        tau_a, tau_b = smc_torque(gains, terms, *inner_reference(config, params, ref, u), ref.f, xi, w if force_integral else None,
                                  f_compared=f_compared, decoupling_weight=w if config.force_decoupling else None)  # fmt: skip
    if f_measured:
        fed_back = f_measured[0] if force_noise is None else f_measured[0] + force_noise
        loop = sampled_force_loop(reduced_terms(plant, x), x[1], tau_a, tau_b, d, params.torque_limit, config.saturation, fed_back,
                                  config.command_scaling)  # fmt: skip
        return loop, fed_back, terms
    if force_noise is not None:  # τ = τ_a + τ_b (f + ν): the noise moves the affine part only
        tau_a = tuple(tau_a[j] + tau_b[j] * force_noise for j in range(2))
    # The force loop closes through the real leg.
    loop = solve_force_loop(reduced_terms(plant, x), x[1], tau_a, tau_b, d, params.torque_limit, config.saturation)
    return loop, (loop.f if force_noise is None else loop.f + force_noise), terms


def force_weight(config: Config, params: Params, terms) -> jax.Array:
    """The integral force law's regular-set weight w of the controller's θ1 (|sin θ1| = |J_2|/l on
    the constraint): the force feedback and its integrator act only where the force is observable
    (MODEL.md §3, `legjax.controllers.smc`)."""
    return smoothstep_regular(_abs_sin_theta1(params, terms), config.s_min)


def _abs_sin_theta1(params: Params, terms) -> jax.Array:
    """|sin θ1| of the controller's θ1, as |J_2| / l on the constraint (J_2 = −l sin θ1)."""
    return jnp.abs(terms.J[1]) / params.nominal.l


def force_integral_update(config: Config, params: Params, terms, xi, f_ref, fed_back):
    """ξ⁺ = ξ + dt·w·(f_d − f_m) (`legjax.controllers.smc`): the integrator holds near sin θ1 = 0,
    where the force is unobservable and its error meaningless."""
    return xi + config.dt * force_weight(config, params, terms) * (f_ref - fed_back)


def force_sensor_pole(config: Config, params: Params):
    """a = exp(−ω_f·dt) of the 'lowpass' force sensor, m⁺ = a·m + (1 − a)·f; 0 for 'delay'."""
    return jnp.exp(-params.force_bandwidth * config.dt) if config.force_sensor == "lowpass" else 0.0


def cleaned_reading(force_samples, reading, a):
    """Config.force_samples 'regular': the controller's copy c_k = m̃_k + δ_k of the force reading
    m̃_k, in which a share q_k = 1 − v_k of each sample is replaced by the force reference, v_k the
    sample's weight (`sample_weight`: 0 near sin θ1 = 0, where the feedback's gate is shut).

    The sensor is m_{k+1} = a·m_k + (1 − a)·f_k, so (1 − a)·f_k = m̃_{k+1} − a·m̃_k (up to the
    reading's noise), and the copy that takes v_k·f_k + q_k·f_d,k in place of f_k is
    c_{k+1} = a·c_k + v_k·(m̃_{k+1} − a·m̃_k) + q_k·(1 − a)·f_d,k, or, with δ = c − m̃,

      δ_{k+1} = a·δ_k + P_k − q_k·m̃_{k+1},   P_k = q_k·(a·m̃_k + (1 − a)·f_d,k)

    (`force_samples_update`): causal, and δ ≡ 0 bit for bit while v ≡ 1, so that a run that never
    leaves the regular set feeds back m̃ itself. force_samples is (δ_{k−1}, P_{k−1}, q_{k−1}).
    Returns (c_k, δ_k)."""
    delta_prev, p_prev, q_prev = force_samples
    delta = a * delta_prev + p_prev - q_prev * reading
    return reading + delta, delta


def sample_weight(config: Config, params: Params, terms) -> jax.Array:
    """v_k of `cleaned_reading`: whether the force sample the sensor takes at this step is kept (1)
    or replaced (0): the smooth regular-set weight with s_min halved, 0 for |sin θ1| < s_min/4 and 1
    beyond 3·s_min/4, centred where the feedback's own weight (`force_weight`) starts to open. The
    samples taken while that gate is shut are the ones replaced; the gate's own band (s_min) would
    also replace the samples of its opening, whose force error the feedback acts on (docs/model.md,
    "Force samples outside the regular set")."""
    return smoothstep_regular(_abs_sin_theta1(params, terms), 0.5 * config.s_min)


def force_samples_update(delta, v, reading, f_ref, a):
    """(δ_k, P_k, q_k) of `cleaned_reading` for the next step: v is `sample_weight` of this step,
    the weight of the force sample the sensor takes now and the controller reads at k + 1."""
    q = 1.0 - v
    return (delta, q * (a * reading + (1.0 - a) * f_ref), q)
