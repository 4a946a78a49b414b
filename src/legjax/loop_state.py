"""What one step of the closed loop carries and emits: the scan's state `LoopState`, a step's
`Sample`, the per-rollout constants `Precomputed`, and `Channels`, how a step reads its delay
lines and its encoder (`legjax.linear` opens them).

The step is written in the scalar components of the equations (tuples of scalars, not small
arrays), so that `vmap` turns every quantity into one contiguous vector over the batch; the
helpers here build and update such tuples.
"""

from typing import NamedTuple

import jax

from legjax import delay as delay_line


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
    f_ref_sensed: tuple  # (f̄_d,): f_d through the force sensor's model (Config.force_reference 'matched'), or ()
    force_integral: tuple  # the SMC's integral of the force error ξ (N·s), or () without an SMC
    force_samples: tuple  # (δ, P, q) of Config.force_samples 'regular' (`inner_loop.force_samples_update`), or ()
    smith_correction: tuple  # the filtered Smith predictor's correction c_f (rad), or ()
    mpc: tuple  # rhmpc's QP solution (a controllers.rhmpc.Warm), whose first move is the torque held, or ()
    diverged: jax.Array  # () bool
    t_diverged: jax.Array  # () s


BUFFERS = ("sensor_buffer", "predictor_buffer", "control_buffer")


class Channels:
    """How a step reads its delay lines and its θ1 encoder: the rollout's own circular buffers
    (`legjax.delay`) and the encoder's value as measured. `legjax.linear` passes channels that
    open them (each read an input of the step, each write an output), so that the linear model is
    this step's own."""

    def delay(self, name: str, buffer, k, value, delay, dt: float, read_first: bool = False, adjoint: str = "transpose"):
        """Store `value` in line `name` ('sensor', 'predictor' or 'control') and read it `delay` s back."""
        return delay_line.delay_step(buffer, k, value, delay, dt, read_first=read_first, adjoint=adjoint)

    def tap(self, name: str, value):
        """The value of signal `name` as it is passed on: 'encoder', θ1 as the inner controller
        measures it; 'command', the LADRC's θ1d* as the SMC receives it."""
        return value


CHANNELS = Channels()


class Precomputed(NamedTuple):
    """Per-rollout constants, computed once outside the scan, as tuples of scalars."""

    disturbance: jax.Array  # the uniform disturbance's draws, (n_draws, 2), or (0, 2)
    leso: object
    beta_c: tuple
    sensor: tuple
    predictor_sensor: tuple


def components(array: jax.Array):
    """An array as nested tuples of its scalar entries (loop-invariant, so computed before the scan)."""
    if array.ndim == 0:
        return array
    return tuple(components(array[i]) for i in range(array.shape[0]))


def linear_update(phi, gamma, state, u):
    """Φ s + Γ u for a discrete block held over the step, component by component."""
    n = len(state)
    out = []
    for i in range(n):
        acc = phi[i][0] * state[0]
        for j in range(1, n):
            acc = acc + phi[i][j] * state[j]
        out.append(acc + gamma[i] * u)
    return tuple(out)
