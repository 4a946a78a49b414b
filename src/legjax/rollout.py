"""One closed-loop rollout: a jit-compiled `lax.scan` over the dt grid.

Per step k (time t_k = k·dt), in this order:
  1. the disturbance d_k and the references at t_k;
  2. for the LADRC schemes, the outer loop: sensor output, delay line, Smith predictor,
     the LESO's measurement and the LADRC command u_k (Eqs. 24-31), which becomes the SMC's
     position reference θ1d* after the control delay;
  3. the inner controller's torque, affine in the measured force, and the exact force loop with
     saturation (MODEL.md §2) give f_k, τ_k (commanded) and the applied torque;
  4. every state advances to t_{k+1}: the leg by RK4 with τ_applied + d held, the LESO, the
     sensors and the predictor's nominal leg by their own discrete updates.
Sample k of the output therefore holds the state at t_k and the controls computed from it.

If the state leaves the valid region (non-finite, |θ1| > 10 rad or |θ̇1| > 1e4 rad/s) or the
controls overflow (u, τ or f non-finite), the run is flagged as diverged at that time and every state
is frozen from there on; outputs that would be non-finite from then on read 0, so all stay finite.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from legjax import delay as delay_line
from legjax.config import LADRC_SCHEMES, Config, Params, validate
from legjax.controllers.ladrc import controller_gains, ladrc_control, leso_discrete, leso_update
from legjax.controllers.mpc import mpc_torque
from legjax.controllers.smc import smc_torque
from legjax.controllers.smith_predictor import smith_measurement
from legjax.disturbance import disturbance
from legjax.force_loop import solve_force_loop
from legjax.linalg import matvec
from legjax.plant import joint_state, reduced_terms, rk4_step
from legjax.reference import reference
from legjax.sensor import sensor_at_rest, sensor_discrete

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


class LoopState(NamedTuple):
    x: jax.Array  # (2,) leg (θ1, θ̇1)
    z: jax.Array  # (N+1,) LESO estimate, or (0,)
    sensor: jax.Array  # (2,) sensor state (y, ẏ), or (0,)
    sensor_buffer: jax.Array  # sensor delay line, or (0,)
    predictor_sensor: jax.Array  # (2,) S' state, or (0,)
    predictor_buffer: jax.Array  # D'^s delay line, or (0,)
    model_x: jax.Array  # (2,) the model predictor's nominal leg, or (0,)
    control_buffer: jax.Array  # D^c delay line on u, or (0,)
    diverged: jax.Array  # () bool
    t_diverged: jax.Array  # () s


class _Precomputed(NamedTuple):
    """Per-rollout constants, computed once outside the scan."""

    leso: object
    beta_c: jax.Array
    sensor: tuple
    predictor_sensor: tuple


_EMPTY = (0,)


def _inner_reference(config: Config, ref, u):
    """θ1d*, θ̇1d*, θ̈1d* handed to the SMC (Eq. 28/31)."""
    if config.scheme not in LADRC_SCHEMES:
        return ref.theta1, ref.dtheta1, ref.ddtheta1
    if config.smc_reference == "feedforward":
        return u, ref.dtheta1, ref.ddtheta1
    return u, jnp.zeros_like(u), jnp.zeros_like(u)


def _inner_loop(config: Config, params: Params, plant, x, ref, u, d):
    """SMC or MPC torque on the leg `plant` at state x, and the exactly solved force loop."""
    terms = reduced_terms(params.nominal, x)
    if config.scheme == "mpc":
        tau_a, tau_b = mpc_torque(params.gains, terms, ref.theta, ref.f)
    else:
        gains = params.gains if config.scheme == "smc" else params.gains.smc
        tau_a, tau_b = smc_torque(gains, terms, *_inner_reference(config, ref, u), ref.f)
    # The force loop closes through the real leg; XLA merges the two evaluations when plant is nominal.
    return solve_force_loop(reduced_terms(plant, x), x[1], tau_a, tau_b, d, params.torque_limit, config.saturation)


def _initial_state(config: Config, params: Params, pre: _Precomputed) -> LoopState:
    dtype = params.x0.dtype
    empty = jnp.zeros(_EMPTY, dtype=dtype)
    x0 = params.x0
    state = LoopState(
        x=x0, z=empty, sensor=empty, sensor_buffer=empty, predictor_sensor=empty,
        predictor_buffer=empty, model_x=empty, control_buffer=empty,
        diverged=jnp.asarray(False), t_diverged=jnp.asarray(-1.0, dtype=dtype),
    )  # fmt: skip
    if config.scheme not in LADRC_SCHEMES:
        return state
    n_sensor = delay_line.buffer_length(config.max_delay, config.dt)
    n_control = delay_line.buffer_length(config.max_control_delay, config.dt)
    z0 = params.gains.z0
    updates = {"z": z0}
    if config.sensor:
        updates["sensor"] = sensor_at_rest(params.sensor, x0[0])
        y0 = updates["sensor"][0]
    else:
        y0 = x0[0]
    if n_sensor:
        updates["sensor_buffer"] = delay_line.delay_init(n_sensor, y0)
    if config.scheme == "sp":
        if config.predictor == "model":
            updates["model_x"] = x0
        if config.sensor:
            updates["predictor_sensor"] = sensor_at_rest(params.predictor_sensor, x0[0])
            y_hat0 = updates["predictor_sensor"][0]
        else:
            y_hat0 = x0[0]
        if n_sensor:
            updates["predictor_buffer"] = delay_line.delay_init(n_sensor, y_hat0)
    if n_control:
        u0 = ladrc_control(params.gains.ladrc, pre.beta_c, z0, reference(params.reference, jnp.zeros_like(x0[0])).theta1)
        updates["control_buffer"] = delay_line.delay_init(n_control, u0)
    return state._replace(**updates)


def _outer_loop(config: Config, params: Params, pre: _Precomputed, state: LoopState, k: jax.Array, ref):
    """The LADRC loop of Eqs. (24)-(31): measurement, LESO, command and the delayed command.

    Returns (u, measurement, next-state updates, delay-line writes): u is the SMC's position
    reference θ1d* (after the control delay), measurement what the LESO sees at t_k; each write is
    (the sample of step k, the sample it replaces), applied by `_freeze`.
    """
    dt = config.dt
    x = state.x
    nxt, writes = {}, {}
    sensed = state.sensor[0] if config.sensor else x[0]
    y = sensed
    if state.sensor_buffer.shape[0]:
        y, replaced = delay_line.delay_read(state.sensor_buffer, k, sensed, params.sensor_delay, dt)
        writes["sensor_buffer"] = (sensed, replaced)
    if config.sensor:
        phi, gamma = pre.sensor
        nxt["sensor"] = matvec(phi, state.sensor) + gamma * x[0]
    measurement = y
    if config.scheme == "sp":
        source = x[0] if config.predictor == "oracle" else state.model_x[0]
        y_hat = state.predictor_sensor[0] if config.sensor else source
        y_hat_delayed = y_hat
        if state.predictor_buffer.shape[0]:
            y_hat_delayed, replaced = delay_line.delay_read(state.predictor_buffer, k, y_hat, params.predictor_delay, dt)
            writes["predictor_buffer"] = (y_hat, replaced)
        if config.sensor:
            phi, gamma = pre.predictor_sensor
            nxt["predictor_sensor"] = matvec(phi, state.predictor_sensor) + gamma * source
        measurement = smith_measurement(y, y_hat, y_hat_delayed)
    u_cmd = ladrc_control(params.gains.ladrc, pre.beta_c, state.z, ref.theta1)
    u = u_cmd
    if state.control_buffer.shape[0]:
        u, replaced = delay_line.delay_read(state.control_buffer, k, u_cmd, params.control_delay, dt)
        writes["control_buffer"] = (u_cmd, replaced)
    # The LESO is driven by the command the LADRC issued (Eq. 24), not by its delayed copy.
    nxt["z"] = leso_update(pre.leso, state.z, u_cmd, measurement)
    if config.scheme == "sp" and config.predictor == "model":
        model = _inner_loop(config, params, params.nominal, state.model_x, ref, u, jnp.zeros(2, dtype=x.dtype))
        nxt["model_x"] = rk4_step(params.nominal, state.model_x, model.tau_applied, dt)
    return u, measurement, nxt, writes


def _freeze(old: LoopState, new: LoopState, writes: dict, frozen: jax.Array, k: jax.Array) -> LoopState:
    """`new`, or `old` where frozen; each delay line gets its step-k sample, or keeps the one it
    held in that slot where frozen. The write is each buffer's last use in the step, so XLA updates
    it in place: O(1) per step rather than a copy of the buffer (docs/performance.md)."""
    out = {name: jnp.where(frozen, getattr(old, name), getattr(new, name)) for name in LoopState._fields if name not in writes}
    for name, (sample, replaced) in writes.items():
        out[name] = delay_line.delay_write(getattr(old, name), k, jnp.where(frozen, replaced, sample))
    return LoopState(**out)


def _step(config: Config, params: Params, pre: _Precomputed, state: LoopState, inputs: tuple[jax.Array, jax.Array]):
    k, d = inputs  # the sample index and the disturbance held over this step
    dt = config.dt
    t = k.astype(params.x0.dtype) * dt
    ref = reference(params.reference, t)
    x = state.x
    if config.scheme in LADRC_SCHEMES:
        u, measurement, nxt, writes = _outer_loop(config, params, pre, state, k, ref)
    else:
        u, measurement, nxt, writes = ref.theta1, x[0], {}, {}
    loop = _inner_loop(config, params, params.plant, x, ref, u, d)
    nxt["x"] = rk4_step(params.plant, x, loop.tau_applied + d, dt)

    candidate = state._replace(**nxt)
    controls = jnp.stack([loop.f, *loop.tau_cmd, u])
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in (candidate.x, candidate.z, candidate.model_x, controls)]))
    bad = ~finite | (jnp.abs(candidate.x[0]) > THETA1_LIMIT) | (jnp.abs(candidate.x[1]) > DTHETA1_LIMIT)
    # Steps past the horizon only pad a checkpointed scan to whole segments: they change nothing.
    bad = bad & (k <= config.n_steps)
    newly = bad & ~state.diverged
    frozen = state.diverged | bad | (k > config.n_steps)
    new_state = _freeze(state, candidate, writes, frozen, k)
    new_state = new_state._replace(diverged=state.diverged | bad, t_diverged=jnp.where(newly, t + dt, state.t_diverged))

    # One packed row per step, one write per step: every other output follows from k, x and the
    # inputs, and `_rollout` derives it after the loop (docs/performance.md).
    sample = jnp.stack([x[0], x[1], loop.f, *loop.tau_cmd, *loop.tau_applied, u, measurement])
    # A diverging controller can overflow (u → ±inf, then f = NaN) while the state is still finite:
    # from the diverging step on, non-finite outputs read 0, so every output stays finite.
    sample = jnp.where(frozen & ~jnp.isfinite(sample), 0.0, sample)
    return new_state, sample


def _precompute(config: Config, params: Params) -> _Precomputed:
    if config.scheme not in LADRC_SCHEMES:
        return _Precomputed(None, jnp.zeros(_EMPTY), None, None)
    gains = params.gains.ladrc
    return _Precomputed(
        leso=leso_discrete(gains, config.order, config.dt, config.leso),
        beta_c=controller_gains(gains.omega_c, config.order),
        sensor=sensor_discrete(params.sensor, config.dt),
        predictor_sensor=sensor_discrete(params.predictor_sensor, config.dt),
    )


def _scan(step, state: LoopState, d: jax.Array, n_samples: int, segment: int | None):
    """`lax.scan` over k = 0 … n_samples − 1 with the disturbances d (n_samples, 2); with `segment`,
    a scan of `jax.checkpoint`-ed segments.

    Reverse mode then stores one carry per segment and recomputes each segment's steps on the way
    back, so memory grows like n/segment + segment instead of n (segment ≈ √n is the optimum).
    """
    if not segment:
        return jax.lax.scan(step, state, (jnp.arange(n_samples), d))
    n_segments = -(-n_samples // segment)
    ks = jnp.arange(n_segments * segment).reshape(n_segments, segment)
    padded = jnp.concatenate([d, jnp.zeros((n_segments * segment - n_samples, 2), d.dtype)])
    inner = jax.checkpoint(lambda carry, seg: jax.lax.scan(step, carry, seg))
    final, samples = jax.lax.scan(inner, state, (ks, padded.reshape(n_segments, segment, 2)))
    return final, samples.reshape((n_segments * segment,) + samples.shape[2:])[:n_samples]


@functools.partial(jax.jit, static_argnums=(0, 3))
def _rollout(config: Config, params: Params, key: jax.Array, checkpoint: int | None = None) -> Trajectory:
    params = jax.tree_util.tree_map(jnp.asarray, params)
    pre = _precompute(config, params)
    state = _initial_state(config, params, pre)
    # Every step's disturbance is drawn up front, in one vectorised call: random bits inside the loop
    # would cost more than the rest of a step (docs/performance.md).
    n_samples = config.n_steps + 1
    d = jax.vmap(lambda k: disturbance(config.disturbance, params.disturbance, key, k, config.dt))(jnp.arange(n_samples))
    step = functools.partial(_step, config, params, pre)
    final, rows = _scan(step, state, d, n_samples, checkpoint)
    t = jnp.arange(n_samples).astype(params.x0.dtype) * config.dt
    ref = jax.vmap(lambda t: reference(params.reference, t))(t)
    theta, dtheta = jax.vmap(joint_state)(rows[:, 0:2])
    return Trajectory(
        t=t, theta=theta, dtheta=dtheta, theta_ref=ref.theta, f=rows[:, 2], f_ref=ref.f, tau=rows[:, 3:5],
        tau_applied=rows[:, 5:7], d=d, regular=jnp.abs(jnp.sin(rows[:, 0])) >= config.s_min, theta1_star=rows[:, 7],
        measurement=rows[:, 8], diverged=final.diverged, t_diverged=final.t_diverged,
    )  # fmt: skip


def default_checkpoint(config: Config) -> int:
    """√(number of samples), the segment length that minimises reverse-mode memory."""
    return max(1, round(math.sqrt(config.n_steps + 1)))


def rollout(config: Config, params: Params, key: jax.Array | None = None, *, checkpoint: int | None = None) -> Trajectory:
    """Simulate `config` with `params` and PRNG `key` (used by the uniform disturbance).

    Jit-compiled per Config; new parameter values (gains, plant, delays, …) reuse the compiled
    rollout. Differentiable with respect to every leaf of `params` and vmappable over keys and
    params. Values are checked first (ValueError) unless called inside a JAX transformation.

    checkpoint: segment length (steps) for rematerialisation in reverse-mode differentiation
      (see `default_checkpoint`); None scans step by step and stores every step's residuals.
      It changes memory and time, never the values.
    """
    validate(config, params)
    if checkpoint is not None and (isinstance(checkpoint, bool) or not isinstance(checkpoint, int) or checkpoint < 1):
        raise ValueError(f"checkpoint={checkpoint!r} must be None or a positive number of steps")
    if key is None:
        key = jax.random.PRNGKey(0)
    return _rollout(config, params, key, checkpoint)
