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
from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax.ahead import precompilable
from legjax.config import Config, Params
from legjax.controllers.ladrc import controller_gains, leso_discrete
from legjax.controllers.rhmpc import cold_start, plan_of, rhmpc_command
from legjax.disturbance import disturbance, draw
from legjax.gains import LADRC_SCHEMES, strongly_typed
from legjax.inner_loop import (
    cleaned_reading,
    force_integral_update,
    force_samples_update,
    force_sensor_pole,
    has_force_integral,
    inner_loop,
    sample_weight,
)
from legjax.loop_state import BUFFERS, CHANNELS, Channels, LoopState, Precomputed, Sample, components
from legjax.noise import draw_unit_noise
from legjax.outer_loop import initial_outer_state, outer_loop
from legjax.plant import joint_state, rk4_step
from legjax.reference import reference
from legjax.regular_set import is_regular
from legjax.scan import batched_like, check_checkpoint, segmented_scan
from legjax.sensor import sensor_discrete
from legjax.validation import validate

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


def _initial_state(config: Config, params: Params, pre: Precomputed, noise0=None) -> LoopState:
    """The loop's state at t = 0; noise0 is the first row of the noise table (or None)."""
    dtype = params.x0.dtype
    empty = jnp.zeros((0,), dtype=dtype)
    x0 = (params.x0[0], params.x0[1])
    state = LoopState(
        x=x0, z=(), sensor=(), sensor_buffer=empty, predictor_sensor=(), predictor_buffer=empty, model_x=(),
        control_buffer=empty, f_measured=(), f_ref_sensed=(), force_integral=(), force_samples=(), smith_correction=(), mpc=(), diverged=jnp.asarray(False),
        t_diverged=jnp.asarray(-1.0, dtype=dtype),
    )  # fmt: skip
    if has_force_integral(config):
        state = state._replace(force_integral=(jnp.zeros_like(x0[0]),))
    if config.force_sensor != "ideal":  # before the first sample, the sensor reads the reference f_d(0)
        state = state._replace(f_measured=(reference(params.reference, jnp.zeros_like(x0[0])).f,))
        if config.force_samples == "regular":  # and every sample before t = 0 counts as regular
            state = state._replace(force_samples=(jnp.zeros_like(x0[0]),) * 3)
    if config.force_reference == "matched" and state.f_measured:  # the sensor's model, started where the sensor is
        state = state._replace(f_ref_sensed=state.f_measured)
    if config.scheme == "rhmpc":  # no plan yet: the first is made at k = 0, its rate cost against τ = 0
        state = state._replace(mpc=cold_start(config.mpc_moves, dtype, x0 if config.mpc_offset_free else None))
    if config.scheme not in LADRC_SCHEMES:
        return state
    return state._replace(**initial_outer_state(config, params, pre, x0, noise0))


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
                             params.torque_limit, settings, first=k == 0)  # fmt: skip

    operand = (jnp.stack(state.x), state.mpc)
    return jax.lax.cond(k % config.mpc_steps == 0, replan, lambda operand: operand[1], operand)


def _all_finite(values) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(values)
    out = jnp.all(jnp.isfinite(leaves[0]))
    for leaf in leaves[1:]:
        out = out & jnp.all(jnp.isfinite(leaf))
    return out


def _step(config: Config, params: Params, pre: Precomputed, state: LoopState, inputs,
          channels: Channels = CHANNELS) -> tuple[LoopState, Sample]:  # fmt: skip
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
        u, measurement, nxt = outer_loop(config, params, pre, state, k, ref, noise, channels)
        u = channels.tap("command", u)  # θ1d* as the SMC receives it (the model predictor's copy is the LADRC's own)
    else:
        u, measurement, nxt = ref.theta1, x[0], {}
    if config.scheme == "rhmpc":
        nxt["mpc"] = _rhmpc_plan(config, params, state._replace(x=x_measured), k)
    force_noise = None if noise is None else params.noise.force * noise[3]
    f_compared = state.f_ref_sensed[0] if state.f_ref_sensed else None  # the matched reference f̄_d, or f_d itself (None)
    a = force_sensor_pole(config, params)
    f_read = state.f_measured
    if state.force_samples:  # the reading with the irregular set's samples replaced (Config.force_samples)
        reading = f_read[0] if force_noise is None else f_read[0] + force_noise
        cleaned, delta = cleaned_reading(state.force_samples, reading, a)
        f_read, force_noise = (cleaned,), None
    loop, fed_back, terms = inner_loop(config, params, params.plant, x, ref, u, d, f_read, nxt.get("mpc", ()),
                                        x_measured=x_measured, force_noise=force_noise, force_integral=state.force_integral,
                                        f_compared=f_compared)  # fmt: skip
    if state.force_integral:
        compared = ref.f if f_compared is None else f_compared
        nxt["force_integral"] = (force_integral_update(config, params, terms, state.force_integral[0], compared, fed_back),)
    if state.force_samples:
        nxt["force_samples"] = force_samples_update(delta, sample_weight(config, params, terms), reading, ref.f, a)
    if state.f_measured:  # the sensor samples this step's force; the controller sees it next step
        nxt["f_measured"] = (a * state.f_measured[0] + (1.0 - a) * loop.f,)
        if state.f_ref_sensed:  # and its model samples this step's reference the same way
            nxt["f_ref_sensed"] = (a * state.f_ref_sensed[0] + (1.0 - a) * ref.f,)
    nxt["x"] = rk4_step(params.plant, x, (loop.tau_applied[0] + d0, loop.tau_applied[1] + d1), dt)

    candidate = state._replace(**nxt)
    finite = _all_finite((candidate.x, candidate.z, candidate.model_x, candidate.f_measured, candidate.force_integral, candidate.force_samples,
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
        if name not in BUFFERS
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


def _precompute(config: Config, params: Params, key: jax.Array) -> Precomputed:
    # The disturbance's random draws are made up front, one per hold interval: random bits inside
    # the loop would cost more than the rest of a step (docs/performance.md).
    table = draw(config.disturbance, params.disturbance, key, config.n_draws)
    if config.scheme not in LADRC_SCHEMES:
        return Precomputed(table, None, (), (), ())
    gains = params.gains.ladrc
    leso = leso_discrete(gains, config.order, config.dt, config.leso)
    return Precomputed(
        disturbance=table,
        leso=type(leso)(*(components(a) for a in leso)),
        beta_c=components(controller_gains(gains.omega_c, config.order)),
        sensor=tuple(components(a) for a in sensor_discrete(params.sensor, config.dt)),
        predictor_sensor=tuple(components(a) for a in sensor_discrete(params.predictor_sensor, config.dt)),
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
    # jnp.asarray(11.0) and a tuned or file-read gain are one program, not two (gains.strongly_typed)
    return _rollout(config, strongly_typed(params), key, checkpoint)
