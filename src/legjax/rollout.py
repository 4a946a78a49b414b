"""The closed loop as one `jax.lax.scan`: leg, sensor, delay lines, LADRC, Smith predictor, SMC/MPC.

Each step at t_k = k·dt does, in order:
  1. the references at t_k and the disturbance d_k (held over the step);
  2. for the LADRC schemes, the outer loop: the sensor output and the delayed measurement, the
     Smith predictor's correction, the LESO input, the LADRC command u and θ1d* after the control delay;
  3. the inner controller's torque, affine in the measured force, and the exact force loop with
     saturation (MODEL.md §2) give f_k, τ_k (commanded) and the applied torque; rhmpc instead
     re-plans at the first step of each control interval (a QP, `controllers.rhmpc`) and holds
     its first move, with no force feedback;
  4. every state advances to t_{k+1}: the leg by RK4 with τ_applied + d held, the LESO, the
     sensors and the predictor's nominal leg by their own discrete updates.
Sample k of the output therefore holds the state at t_k and the controls computed from it.

Sensor errors (MODEL.md §9): the inner loop's controller works on the measured reduced state
(θ1 + b + ν_θ1, θ̇1 + ν_θ̇1), encoder bias b and white noise ν, while the force loop and the plant
use the true one; the outer sensor's delayed output gets its own noise, and the force the SMC
feeds back its own. Without Config.sensor_errors every measurement is exact (and the program is the one without them).

The step is written in the scalar components of the equations (pairs and tuples of scalars, not
small arrays), so that `vmap` turns every quantity into one contiguous vector over the batch, which
XLA vectorises; docs/performance.md has the measurements behind this and the other layout choices.

If the state leaves the valid region (non-finite, |θ1| > 10 rad or |θ̇1| > 1e4 rad/s) or the
controls overflow (u, τ or f non-finite), the run is flagged as diverged at that time and every state
but the delay lines is frozen from there on (the delay lines go on recording the frozen signals);
outputs that would be non-finite from then on read 0, so all stay finite.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax import delay as delay_line
from legjax.ahead import precompilable
from legjax.config import LADRC_SCHEMES, Config, Params, strongly_typed, validate
from legjax.controllers.ladrc import controller_gains, ladrc_control, leso_discrete, leso_update
from legjax.controllers.mpc import mpc_torque
from legjax.controllers.rhmpc import cold_start, plan_of, rhmpc_command
from legjax.controllers.smc import smc_torque
from legjax.controllers.smith_predictor import filtered_correction, smith_measurement
from legjax.disturbance import disturbance, draw
from legjax.force_loop import sampled_force_loop, solve_force_loop
from legjax.noise import draw_unit_noise
from legjax.plant import joint_state, reduced_terms, rk4_step
from legjax.reference import reference, theta1_derivatives
from legjax.sensor import sensor_at_rest, sensor_discrete
from legjax.trig import sincos

THETA1_LIMIT = 10.0  # rad, MODEL.md §7
DTHETA1_LIMIT = 1e4  # rad/s: a finite but absurd speed would overflow the torques one step later


class Trajectory(NamedTuple):
    """Samples at t_k = k·dt, k = 0 … n_steps (n = n_steps + 1 rows)."""

    t: jax.Array  # (n,) s
    theta: jax.Array  # (n, 2) rad
    dtheta: jax.Array  # (n, 2) rad/s
    theta_ref: jax.Array  # (n, 2) rad
    f: jax.Array  # (n,) contact force, N
    f_ref: jax.Array  # (n,) N
    tau: jax.Array  # (n, 2) commanded joint torque, N·m
    tau_applied: jax.Array  # (n, 2) after saturation, N·m
    d: jax.Array  # (n, 2) disturbance torque, N·m
    regular: jax.Array  # (n,) bool, |sin θ1| ≥ s_min
    theta1_star: jax.Array  # (n,) the SMC's position reference θ1d* (rad): θ1d, or the LADRC output
    measurement: jax.Array  # (n,) what the LESO measures (rad); θ1 for mpc and smc
    diverged: jax.Array  # () bool
    t_diverged: jax.Array  # () s; −1 when the run did not diverge


class Sample(NamedTuple):
    """What step k emits: the state at t_k and the controls computed from it (scalars)."""

    theta1: jax.Array
    dtheta1: jax.Array
    f: jax.Array
    tau: tuple  # commanded (τ1, τ2)
    tau_applied: tuple
    theta1_star: jax.Array
    measurement: jax.Array
    regular: jax.Array  # bool, |sin θ1| ≥ s_min


class LoopState(NamedTuple):
    x: tuple  # leg (θ1, θ̇1)
    z: tuple  # LESO estimate ẑ (N+1 scalars), or ()
    sensor: tuple  # sensor state (y, ẏ), or ()
    sensor_buffer: jax.Array  # sensor delay line, or (0,)
    predictor_sensor: tuple  # S' state (y, ẏ), or ()
    predictor_buffer: jax.Array  # D'^s delay line, or (0,)
    model_x: tuple  # the model predictor's nominal leg (θ1, θ̇1), or ()
    control_buffer: jax.Array  # D^c delay line on u, or (0,)
    f_measured: tuple  # the sampled force sensor's output (f_m,), or () for the ideal sensor
    force_integral: tuple  # the SMC's integral of the force error ξ (N·s), or () without an SMC
    smith_correction: tuple  # the filtered Smith predictor's correction c_f (rad), or ()
    mpc: tuple  # rhmpc's QP solution (a controllers.rhmpc.Warm), whose first move is the torque held, or ()
    diverged: jax.Array  # () bool
    t_diverged: jax.Array  # () s


_BUFFERS = ("sensor_buffer", "predictor_buffer", "control_buffer")


class Channels:
    """How a step reads its delay lines and its θ1 encoder: the rollout's own circular buffers
    (`legjax.delay`) and the encoder's value as measured. `legjax.linear` passes channels that
    open them (each read an input of the step, each write an output), so that the linear model is
    this step's own."""

    def delay(self, name: str, buffer, k, value, delay, dt: float, read_first: bool = False):
        """Store `value` in line `name` ('sensor', 'predictor' or 'control') and read it `delay` s back."""
        return delay_line.delay_step(buffer, k, value, delay, dt, read_first=read_first)

    def tap(self, name: str, value):
        """The value of signal `name` as it is passed on: 'encoder', θ1 as the inner controller
        measures it; 'command', the LADRC's θ1d* as the SMC receives it."""
        return value


_CHANNELS = Channels()


class _Precomputed(NamedTuple):
    """Per-rollout constants, computed once outside the scan, as tuples of scalars."""

    disturbance: jax.Array  # the uniform disturbance's draws, (n_draws, 2), or (0, 2)
    leso: object
    beta_c: tuple
    sensor: tuple
    predictor_sensor: tuple


def _components(array: jax.Array):
    """An array as nested tuples of its scalar entries (loop-invariant, so computed before the scan)."""
    if array.ndim == 0:
        return array
    return tuple(_components(array[i]) for i in range(array.shape[0]))


def _linear_update(phi, gamma, state, u):
    """Φ s + Γ u for a discrete block held over the step, component by component."""
    n = len(state)
    out = []
    for i in range(n):
        acc = phi[i][0] * state[0]
        for j in range(1, n):
            acc = acc + phi[i][j] * state[j]
        out.append(acc + gamma[i] * u)
    return tuple(out)


def _inner_reference(config: Config, params: Params, ref, u):
    """θ1d*, θ̇1d*, θ̈1d* handed to the SMC (Eq. 28/31)."""
    if config.scheme not in LADRC_SCHEMES:
        return ref.theta1, ref.dtheta1, ref.ddtheta1
    if config.smc_reference == "feedforward":
        return u, ref.dtheta1, ref.ddtheta1
    k_ff = params.gains.k_ff  # 0 (Table 2): the paper's set-point mode
    return u, k_ff * ref.dtheta1, k_ff * ref.ddtheta1


def _has_force_integral(config: Config) -> bool:
    return config.force_law == "integral"


def _inner_loop(config: Config, params: Params, plant, x, ref, u, d, f_measured=(), mpc=(), *, x_measured=None,
                force_noise=None, force_integral=()):  # fmt: skip
    """SMC or MPC torque on the leg `plant` at state x, and the exactly solved force loop (or, with
    a sampled force sensor, the force the command causes). rhmpc applies the torque it holds.

    x_measured: the state the controller sees (default x); force_noise: the force sensor's noise
    added to the force fed back; force_integral: (ξ,) of the SMC's integral force law, or ().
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
        xi, w = (force_integral[0], _force_weight(config, params, terms)) if force_integral else (None, None)
        tau_a, tau_b = smc_torque(gains, terms, *_inner_reference(config, params, ref, u), ref.f, xi, w)
    if f_measured:
        fed_back = f_measured[0] if force_noise is None else f_measured[0] + force_noise
        loop = sampled_force_loop(reduced_terms(plant, x), x[1], tau_a, tau_b, d, params.torque_limit, config.saturation, fed_back)
        return loop, fed_back, terms
    if force_noise is not None:  # τ = τ_a + τ_b (f + ν): the noise moves the affine part only
        tau_a = tuple(tau_a[j] + tau_b[j] * force_noise for j in range(2))
    # The force loop closes through the real leg.
    loop = solve_force_loop(reduced_terms(plant, x), x[1], tau_a, tau_b, d, params.torque_limit, config.saturation)
    return loop, (loop.f if force_noise is None else loop.f + force_noise), terms


def _force_weight(config: Config, params: Params, terms) -> jax.Array:
    """The integral force law's regular-set weight w of the controller's θ1 (|sin θ1| = |J_2|/l on
    the constraint): the force feedback and its integrator act only where the force is observable
    (MODEL.md §3, `legjax.controllers.smc`)."""
    return _smoothstep_regular(jnp.abs(terms.J[1]) / params.nominal.l, config.s_min)


def _force_integral_update(config: Config, params: Params, terms, xi, f_ref, fed_back):
    """ξ⁺ = ξ + dt·w·(f_d − f_m) (`legjax.controllers.smc`): the integrator holds near sin θ1 = 0,
    where the force is unobservable and its error meaningless."""
    return xi + config.dt * _force_weight(config, params, terms) * (f_ref - fed_back)


def _initial_state(config: Config, params: Params, pre: _Precomputed, noise0=None) -> LoopState:
    """The loop's state at t = 0; noise0 is the first row of the noise table (or None)."""
    dtype = params.x0.dtype
    empty = jnp.zeros((0,), dtype=dtype)
    x0 = (params.x0[0], params.x0[1])
    state = LoopState(
        x=x0, z=(), sensor=(), sensor_buffer=empty, predictor_sensor=(), predictor_buffer=empty, model_x=(),
        control_buffer=empty, f_measured=(), force_integral=(), smith_correction=(), mpc=(), diverged=jnp.asarray(False),
        t_diverged=jnp.asarray(-1.0, dtype=dtype),
    )  # fmt: skip
    if _has_force_integral(config):
        state = state._replace(force_integral=(jnp.zeros_like(x0[0]),))
    if config.force_sensor != "ideal":  # before the first sample, the sensor reads the reference f_d(0)
        state = state._replace(f_measured=(reference(params.reference, jnp.zeros_like(x0[0])).f,))
    if config.scheme == "rhmpc":  # no plan yet: the first is made at k = 0, its rate cost against τ = 0
        state = state._replace(mpc=cold_start(config.mpc_moves, dtype))
    if config.scheme not in LADRC_SCHEMES:
        return state
    n_sensor = delay_line.buffer_length(config.max_delay, config.dt)
    n_control = delay_line.buffer_length(config.max_control_delay, config.dt)
    z0 = _components(params.gains.z0)
    updates = {}
    if config.sensor:
        updates["sensor"] = _components(sensor_at_rest(params.sensor, x0[0]))
        y0 = updates["sensor"][0]
    else:
        y0 = x0[0]
    if n_sensor:
        updates["sensor_buffer"] = delay_line.delay_init(n_sensor, y0)
    first_measurement = y0 if noise0 is None else y0 + params.noise.outer * noise0[2]
    if config.scheme == "sp":
        # The model predictor's leg starts where the (biased) encoders say the leg is.
        source0 = x0[0] + params.encoder_bias if config.predictor == "model" and config.sensor_errors else x0[0]
        if config.predictor == "model":
            updates["model_x"] = (source0, x0[1])
        if config.sensor:
            updates["predictor_sensor"] = _components(sensor_at_rest(params.predictor_sensor, source0))
            y_hat0 = updates["predictor_sensor"][0]
        else:
            y_hat0 = source0
        if n_sensor:
            updates["predictor_buffer"] = delay_line.delay_init(n_sensor, y_hat0)
        # ŷ(0) as the LESO sees it (k_pv's blend) and its first measurement, Eq. (31) at t = 0 where the
        # predictor's delay line still holds ŷ(0): ŷ_seen(0) + (y(0) − ŷ(0)), written y(0) + (ŷ_seen(0) − ŷ(0))
        # so that it is y(0) bit for bit where the blend vanishes (k_pv = 0, or S' of unit DC gain).
        y_hat_seen0 = y_hat0 + params.gains.k_pv * (source0 - y_hat0) if config.sensor else y_hat0
        if config.smith_filter:  # the filter starts at the first correction, y(0) − ŷ(0)
            updates["smith_correction"] = (first_measurement - y_hat0,)
        if config.outer_feedback == "cut":
            first_measurement = y_hat_seen0
        else:
            first_measurement = first_measurement + (y_hat_seen0 - y_hat0)
    ref0 = reference(params.reference, jnp.zeros_like(x0[0]))
    if config.z0_mode != "absolute":  # ẑ1(0) = y(0) + z0_1: the LESO starts at its first measurement
        z0 = (first_measurement + z0[0],) + tuple(z0[1:])
    if config.z0_mode == "bumpless":
        z0 = _bumpless_z0(config, params, pre, z0, ref0, first_measurement)
    updates["z"] = z0
    if n_control:
        u0 = ladrc_control(params.gains.ladrc, pre.beta_c, z0, ref0.theta1, _reference_feedforward(config, params, ref0))
        updates["control_buffer"] = delay_line.delay_init(n_control, u0)
    return state._replace(**updates)


def _bumpless_z0(config: Config, params: Params, pre: _Precomputed, z0: tuple, ref0, y0) -> tuple:
    """z0_mode='bumpless': ẑ_{N+1}(0) = z0_{N+1} + the total disturbance at which Eq. (27) hands
    the SMC θ1d*(0) = y(0), the LESO's first measurement (ADRC's bumpless start: the observer's
    disturbance estimate starts where the loop is at rest, so the SMC sees no position error at
    t = 0). u is affine in ẑ_{N+1} with slope −1/b0 (β_c(N+1) = 1), so the value is exact; with
    z0_{N+1} ≠ 0, θ1d*(0) = y(0) − z0_{N+1}/b0."""
    feedforward = _reference_feedforward(config, params, ref0)
    zero_last = z0[:-1] + (jnp.zeros_like(z0[-1]),)
    u_rest = ladrc_control(params.gains.ladrc, pre.beta_c, zero_last, ref0.theta1, feedforward)
    at_rest = params.gains.ladrc.b0 * (u_rest - y0)
    return z0[:-1] + (z0[-1] + at_rest,)


def _reference_feedforward(config: Config, params: Params, ref) -> tuple:
    """k_rf·(θ1d', …, θ1d^(N)) for the LADRC's tracking form (controllers.ladrc.ladrc_control)."""
    k_rf = params.gains.k_rf
    return tuple(k_rf * r for r in theta1_derivatives(params.reference, ref, config.order))


def _outer_loop(config: Config, params: Params, pre: _Precomputed, state: LoopState, k: jax.Array, ref, noise=None,
                channels: Channels = _CHANNELS):  # fmt: skip
    """The LADRC loop of Eqs. (24)-(31): measurement, LESO, command and the delayed command.

    Returns (u, measurement, next-state updates): u is the SMC's position reference θ1d* (after the
    control delay), measurement what the LESO sees at t_k.
    """
    dt = config.dt
    x = state.x
    nxt = {}
    sensed = state.sensor[0] if config.sensor else x[0]
    y = sensed
    if state.sensor_buffer.shape[0]:
        y, nxt["sensor_buffer"] = channels.delay("sensor", state.sensor_buffer, k, sensed, params.sensor_delay, dt,
                                                 read_first=config.sensor_delay_varies)  # fmt: skip
    if config.sensor:
        nxt["sensor"] = _linear_update(*pre.sensor, state.sensor, x[0])
    if noise is not None:  # the outer sensor's white noise, on the sample the LESO reads
        y = y + params.noise.outer * noise[2]
    measurement = y
    if config.scheme == "sp":
        source = x[0] if config.predictor == "oracle" else state.model_x[0]
        y_hat = state.predictor_sensor[0] if config.sensor else source
        y_hat_delayed = y_hat
        if state.predictor_buffer.shape[0]:
            y_hat_delayed, nxt["predictor_buffer"] = channels.delay("predictor", state.predictor_buffer, k, y_hat, params.predictor_delay, dt)
        if config.sensor:
            nxt["predictor_sensor"] = _linear_update(*pre.predictor_sensor, state.predictor_sensor, source)
        if config.sensor:  # k_pv blends the sensed prediction S'(θ̂1) with θ̂1 itself (0: Eq. 30)
            y_hat = y_hat + params.gains.k_pv * (source - y_hat)
        # Cut (an ablation): the LESO sees the prediction alone, never the delayed measurement.
        if config.outer_feedback == "cut":
            measurement = y_hat
        elif config.smith_filter:
            c_f = filtered_correction(state.smith_correction[0], y - y_hat_delayed, params.gains.Tf, dt)
            nxt["smith_correction"] = (c_f,)
            measurement = y_hat + c_f
        else:
            measurement = smith_measurement(y, y_hat, y_hat_delayed)
    u_cmd = ladrc_control(params.gains.ladrc, pre.beta_c, state.z, ref.theta1, _reference_feedforward(config, params, ref))
    u = u_cmd
    if state.control_buffer.shape[0]:
        u, nxt["control_buffer"] = channels.delay("control", state.control_buffer, k, u_cmd, params.control_delay, dt)
    # The LESO is driven by the command the LADRC issued (Eq. 24), not by its delayed copy.
    nxt["z"] = leso_update(pre.leso, state.z, u_cmd, measurement)
    if config.scheme == "sp" and config.predictor == "model":
        zero = jnp.zeros_like(x[0])
        model, _, _ = _inner_loop(config, params, params.nominal, state.model_x, ref, u, (zero, zero), force_integral=state.force_integral)
        nxt["model_x"] = rk4_step(params.nominal, state.model_x, model.tau_applied, dt)
    return u, measurement, nxt


def _rhmpc_plan(config: Config, params: Params, state: LoopState, k: jax.Array):
    """rhmpc's QP solution after step k: re-planned at the first step of each interval, else kept.

    k is the scan's index, never batched, so under `vmap` this stays a branch (not a select that
    would solve the QP at every step)."""
    settings = config.mpc_settings

    def replan(operand):
        x, warm = operand
        t = k.astype(x.dtype) * config.dt + settings.interval * jnp.arange(settings.horizon + 1, dtype=x.dtype)
        refs = jax.vmap(lambda t: reference(params.reference, t))(t)
        tau_prev = plan_of(warm, params.torque_limit)[0]  # held over the interval now ending
        return rhmpc_command(params.gains, params.nominal, x, warm, tau_prev, refs.theta1, refs.dtheta1, refs.f[:-1],
                             params.torque_limit, settings)  # fmt: skip

    operand = (jnp.stack(state.x), state.mpc)
    return jax.lax.cond(k % config.mpc_steps == 0, replan, lambda operand: operand[1], operand)


def _all_finite(values) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(values)
    out = jnp.all(jnp.isfinite(leaves[0]))
    for leaf in leaves[1:]:
        out = out & jnp.all(jnp.isfinite(leaf))
    return out


def _step(config: Config, params: Params, pre: _Precomputed, state: LoopState, inputs,
          channels: Channels = _CHANNELS) -> tuple[LoopState, Sample]:  # fmt: skip
    k, ref = inputs[0], inputs[1]  # the sample index and the references at t_k
    noise = inputs[2] if len(inputs) > 2 else None  # unit normals of this sample (legjax.noise), or None
    d0, d1 = d = disturbance(config.disturbance, params.disturbance, pre.disturbance, k, config.dt, config.load_step)
    dt = config.dt
    t = k.astype(params.x0.dtype) * dt
    x = state.x
    # What the encoders report to the inner loop (MODEL.md §9): bias b on θ1, white noise on both.
    x_measured = x
    if config.sensor_errors:
        x_measured = (x[0] + params.encoder_bias + params.noise.theta1 * noise[0], x[1] + params.noise.dtheta1 * noise[1])
    x_measured = (channels.tap("encoder", x_measured[0]), x_measured[1])
    if config.scheme in LADRC_SCHEMES:
        u, measurement, nxt = _outer_loop(config, params, pre, state, k, ref, noise, channels)
        u = channels.tap("command", u)  # θ1d* as the SMC receives it (the model predictor's copy is the LADRC's own)
    else:
        u, measurement, nxt = ref.theta1, x[0], {}
    if config.scheme == "rhmpc":
        nxt["mpc"] = _rhmpc_plan(config, params, state._replace(x=x_measured), k)
    force_noise = None if noise is None else params.noise.force * noise[3]
    loop, fed_back, terms = _inner_loop(config, params, params.plant, x, ref, u, d, state.f_measured, nxt.get("mpc", ()),
                                        x_measured=x_measured, force_noise=force_noise, force_integral=state.force_integral)  # fmt: skip
    if state.force_integral:
        nxt["force_integral"] = (_force_integral_update(config, params, terms, state.force_integral[0], ref.f, fed_back),)
    if state.f_measured:  # the sensor samples this step's force; the controller sees it next step
        a = jnp.exp(-params.force_bandwidth * dt) if config.force_sensor == "lowpass" else 0.0
        nxt["f_measured"] = (a * state.f_measured[0] + (1.0 - a) * loop.f,)
    nxt["x"] = rk4_step(params.plant, x, (loop.tau_applied[0] + d0, loop.tau_applied[1] + d1), dt)

    candidate = state._replace(**nxt)
    finite = _all_finite((candidate.x, candidate.z, candidate.model_x, candidate.f_measured, candidate.force_integral,
                          candidate.smith_correction, candidate.mpc,
                          loop.f, loop.tau_cmd, u))  # fmt: skip
    bad = ~finite | (jnp.abs(candidate.x[0]) > THETA1_LIMIT) | (jnp.abs(candidate.x[1]) > DTHETA1_LIMIT)
    # Steps past the horizon only pad a segmented scan to whole segments: they change nothing.
    bad = bad & (k <= config.n_steps)
    newly = bad & ~state.diverged
    frozen = state.diverged | bad | (k > config.n_steps)
    kept = {
        name: jax.tree_util.tree_map(lambda old, new: jnp.where(frozen, old, new), getattr(state, name), getattr(candidate, name))
        for name in LoopState._fields
        if name not in _BUFFERS
    }
    new_state = candidate._replace(**kept)._replace(diverged=state.diverged | bad, t_diverged=jnp.where(newly, t + dt, state.t_diverged))

    # A diverging controller can overflow (u → ±inf, then f = NaN) while the state is still finite:
    # non-finite outputs read 0, so every output stays finite. (Only a diverging step has them: a
    # non-finite control flags the step as bad. Testing `frozen` here as well would make every
    # output wait for the RK4 step.)
    def clean(v):
        return jnp.where(jnp.isfinite(v), v, 0.0)

    sample = Sample(x[0], x[1], loop.f, loop.tau_cmd, loop.tau_applied, u, measurement, None)
    return new_state, jax.tree_util.tree_map(clean, sample)._replace(regular=is_regular(x[0], config.s_min))


def _precompute(config: Config, params: Params, key: jax.Array) -> _Precomputed:
    # The disturbance's random draws are made up front, one per hold interval: random bits inside
    # the loop would cost more than the rest of a step (docs/performance.md).
    table = draw(config.disturbance, params.disturbance, key, config.n_draws)
    if config.scheme not in LADRC_SCHEMES:
        return _Precomputed(table, None, (), (), ())
    gains = params.gains.ladrc
    leso = leso_discrete(gains, config.order, config.dt, config.leso)
    return _Precomputed(
        disturbance=table,
        leso=type(leso)(*(_components(a) for a in leso)),
        beta_c=_components(controller_gains(gains.omega_c, config.order)),
        sensor=tuple(_components(a) for a in sensor_discrete(params.sensor, config.dt)),
        predictor_sensor=tuple(_components(a) for a in sensor_discrete(params.predictor_sensor, config.dt)),
    )


def closed_loop(config: Config, params: Params, key: jax.Array):
    """The step function, its initial state and its inputs for every sample: k, the references
    at t_k (computed before the loop, vectorised) and, with Config.sensor_errors, the unit
    normals of each sample (drawn up front from the key's noise stream, `legjax.noise`)."""
    params = jax.tree_util.tree_map(jnp.asarray, params)
    pre = _precompute(config, params, key)
    k = jnp.arange(config.n_steps + 1)
    inputs = (k, references(config, params, k))
    noise0 = None
    if config.sensor_errors:
        table = draw_unit_noise(key, config.n_steps + 1, params.x0.dtype)
        inputs, noise0 = inputs + (table,), table[0]
    state = _initial_state(config, params, pre, noise0)
    return functools.partial(_step, config, params, pre), state, inputs


def references(config: Config, params: Params, k: jax.Array):
    """The references at t_k = k·dt, vectorised over k."""
    return jax.vmap(lambda t: reference(params.reference, t))(k.astype(params.x0.dtype) * config.dt)


def disturbances(config: Config, params: Params, key: jax.Array, k: jax.Array) -> jax.Array:
    """d at samples k, (len(k), 2), as the rollout applies it."""
    table = draw(config.disturbance, params.disturbance, key, config.n_draws)
    return jnp.stack(jax.vmap(lambda k: disturbance(config.disturbance, params.disturbance, table, k, config.dt, config.load_step))(k), axis=1)


def batched_like(carry, params: Params, key: jax.Array):
    """The scan's initial carry, unchanged in value, but batched wherever the rollout's inputs are
    and with a tangent wherever the gains have one.

    Under `vmap`, `lax.scan` finds which carries are batched by a fixpoint that re-batches the
    whole step once per round of promotions (the divergence flag, the metrics' sums and the delay
    lines start unbatched: 3 passes over the 1 500-equation step under the rollouts' vmap); under
    `jvp` it finds the carries with a tangent the same way, and `jacfwd`'s vmap then batches the
    3 000-equation tangent step 4 times. Started batched and with tangents, each needs one pass
    (docs/performance.md, "The main job's time"). The values: `where(p, x, x)` is x; x − 0·s² is x
    for every x, −0.0 included (0·s² is +0.0 where s² is finite, which p requires).
    """
    gains = [g for g in jax.tree_util.tree_leaves(params.gains) if jnp.issubdtype(g.dtype, jnp.floating)]
    square = sum(jnp.sum(g * g) for g in gains) if gains else jnp.zeros((), params.x0.dtype)
    anchor = jnp.all(key == key) & jnp.isfinite(square)
    for leaf in jax.tree_util.tree_leaves(params):
        anchor = anchor & jnp.all(leaf == leaf)

    def start(x):
        if jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.where(anchor, x - 0.0 * square, x)
        return jnp.where(anchor, x, x)

    return jax.tree_util.tree_map(start, carry)


def segmented_scan(step, state, inputs, n_samples: int, segment: int, *, remat: bool, keep: str):
    """`lax.scan` of `step` over the first n_samples entries of `inputs`, as a scan of segments.

    The inputs are padded to whole segments with indices past the horizon (the step makes those no-ops).
    remat: `jax.checkpoint` each segment, so that reverse mode stores one carry per segment and
      recomputes the segment's steps on the way back: memory grows like n/segment + segment instead
      of n (segment ≈ √n is the optimum).
    keep: 'all' returns every step's output (n_samples, …); 'first' only each segment's first (one
      per segment); 'none' nothing.
    """
    n_segments = -(-n_samples // segment)
    pad = n_segments * segment - n_samples
    k, rest = inputs[0], inputs[1:]
    padded = (jnp.concatenate([k, n_samples + jnp.arange(pad, dtype=k.dtype)]),) + jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.zeros((pad,) + x.shape[1:], x.dtype)]), rest
    )
    segments = jax.tree_util.tree_map(lambda x: x.reshape((n_segments, segment) + x.shape[1:]), padded)

    def inner(carry, xs):
        carry, ys = jax.lax.scan(step, carry, xs)
        if keep == "first":
            return carry, jax.tree_util.tree_map(lambda y: y[0], ys)
        return carry, (ys if keep == "all" else None)

    final, ys = jax.lax.scan(jax.checkpoint(inner) if remat else inner, state, segments)
    if keep == "all":
        ys = jax.tree_util.tree_map(lambda y: y.reshape((n_segments * segment,) + y.shape[2:])[:n_samples], ys)
    return final, ys


def _check_environment() -> None:
    """Warn, once per process (legjax.backend.warn_environment), when a rollout runs in float32
    or without legjax's XLA settings; the warning points at the caller of rollout or rollout_metrics."""
    from legjax.backend import warn_environment

    warn_environment(stacklevel=3)


@precompilable(static_argnums=(0, 3))
def _rollout(config: Config, params: Params, key: jax.Array, checkpoint: int | None = None) -> Trajectory:
    step, state, inputs = closed_loop(config, params, key)
    state = batched_like(state, params, key)
    n_samples = config.n_steps + 1
    if checkpoint:
        final, samples = segmented_scan(step, state, inputs, n_samples, checkpoint, remat=True, keep="all")
    else:
        final, samples = jax.lax.scan(step, state, inputs)
    # One packed row per step, one write per step: every other output follows from k, x and the
    # inputs, and is derived here, after the loop (docs/performance.md).
    rows = jnp.stack(jax.tree_util.tree_leaves(samples._replace(regular=None)), axis=1)  # θ1, θ̇1, f, τ, τ applied, θ1d*, measurement
    k, ref = inputs[0], inputs[1]
    theta, dtheta = jax.vmap(joint_state)(rows[:, 0:2])
    return Trajectory(
        t=k.astype(params.x0.dtype) * config.dt, theta=theta, dtheta=dtheta, theta_ref=ref.theta, f=rows[:, 2], f_ref=ref.f,
        tau=rows[:, 3:5], tau_applied=rows[:, 5:7], d=disturbances(config, params, key, k), regular=samples.regular,
        theta1_star=rows[:, 7], measurement=rows[:, 8], diverged=final.diverged, t_diverged=final.t_diverged,
    )  # fmt: skip


def is_regular(theta1: jax.Array, s_min: float) -> jax.Array:
    """The regular set |sin θ1| ≥ s_min of MODEL.md §3, where the force is observable."""
    return jnp.abs(sincos(theta1)[0]) >= s_min


def regular_weight(theta1: jax.Array, s_min: float) -> jax.Array:
    """A C¹ version of the regular-set indicator for the tuning loss: smoothstep of |sin θ1| over
    [s_min/2, 3·s_min/2], so 0 deep in the singular band, ½ at its edge and 1 on the regular set
    beyond 1.5·s_min. (The metrics keep the hard mask.)"""
    return _smoothstep_regular(jnp.abs(sincos(theta1)[0]), s_min)


def _smoothstep_regular(abs_sin: jax.Array, s_min: float) -> jax.Array:
    if s_min == 0.0:
        return jnp.ones_like(abs_sin)
    x = jnp.clip((abs_sin - 0.5 * s_min) / s_min, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def default_checkpoint(config: Config) -> int:
    """√(number of samples), the segment length that minimises reverse-mode memory."""
    return max(1, round(math.sqrt(config.n_steps + 1)))


def check_checkpoint(checkpoint) -> None:
    if checkpoint is not None and (isinstance(checkpoint, bool) or not isinstance(checkpoint, int) or checkpoint < 1):
        raise ValueError(f"checkpoint={checkpoint!r} must be None or a positive number of steps")


def rollout_program(config: Config, params: Params, key: jax.Array | None = None, *, checkpoint: int | None = None) -> tuple:
    """(function, *arguments) of the program `rollout` compiles for these arguments, for `legjax.ahead`."""
    return (_rollout, config, strongly_typed(params), jax.random.PRNGKey(0) if key is None else key, checkpoint)


def rollout(config: Config, params: Params, key: jax.Array | None = None, *, checkpoint: int | None = None) -> Trajectory:
    """Simulate `config` with `params` and PRNG `key` (used by the uniform disturbance).

    Jit-compiled per Config; new parameter values (gains, plant, delays, …) reuse the compiled
    rollout. Differentiable with respect to every leaf of `params` and vmappable over keys and
    params. Values are checked first (ValueError) unless called inside a JAX transformation.
    Batched studies and losses that need only the metrics should call `legjax.rollout_metrics`,
    which keeps no trajectory.

    checkpoint: segment length (steps) for rematerialisation in reverse-mode differentiation
      (see `default_checkpoint`); None scans step by step and stores every step's residuals.
      It changes memory and time, never the values.
    """
    validate(config, params)
    check_checkpoint(checkpoint)
    _check_environment()
    if key is None:
        key = jax.random.PRNGKey(0)
    # jnp.asarray(11.0) and a tuned or file-read gain are one program, not two (config.strongly_typed)
    return _rollout(config, strongly_typed(params), key, checkpoint)
