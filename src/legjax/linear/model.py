"""The opened one-step map and its linearisation about an equilibrium (see `legjax.linear`)."""

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from legjax.checks import InputError
from legjax.config import Config, Params
from legjax.disturbance import default_disturbance
from legjax.gains import LADRC_SCHEMES, strongly_typed

# The step and its state, as the rollout runs them: the linear model is theirs (legjax.linear's docstring).
from legjax.loop_state import BUFFERS
from legjax.reference import ReferenceParams, reference
from legjax.rollout import _initial_state, _precompute, _step
from legjax.validation import validate

CHANNELS = ("measurement", "predictor", "control", "command", "encoder")
_UNDELAYED = ("command", "encoder")
_DELAY_FIELDS = {"measurement": "sensor_delay", "predictor": "predictor_delay", "control": "control_delay"}
_LINE_OF = {"sensor": "measurement", "predictor": "predictor", "control": "control"}
# The LoopState fields that are states of the linear model (the delay lines are channels; the
# divergence flags are constant about an equilibrium, as is f_ref_sensed, the force reference's
# filter, which no state drives, and force_samples, zero in the regular set, where the samples'
# weight is 1 and flat; rhmpc's plan is refused).
_STATE_FIELDS = ("x", "z", "sensor", "predictor_sensor", "model_x", "f_measured", "force_integral", "smith_correction")
_STATE_NAMES = {"x": ("θ1", "θ̇1"), "sensor": ("y", "ẏ"), "predictor_sensor": ("ŷ", "ŷ'"), "model_x": ("θ̂1", "θ̂̇1"),
                "f_measured": ("f_m",), "force_integral": ("ξ",), "smith_correction": ("c_f",)}  # fmt: skip


class Linearization(NamedTuple):
    """The opened one-step map about an equilibrium (module docstring). Arrays are NumPy float64."""

    A: np.ndarray  # (n_s, n_s)
    B: np.ndarray  # (n_s, n_c): from the channels' reads w
    C: np.ndarray  # (n_c, n_s): the channels' writes v
    D: np.ndarray  # (n_c, n_c)
    E: np.ndarray  # (n_s,): from a step r of the position reference θ1d (rad)
    F: np.ndarray  # (n_c,)
    dt: float
    states: tuple  # names of s's components
    channels: tuple  # names of the channels, a subset of CHANNELS in that order
    delays: np.ndarray  # (n_c,) each channel's delay (s) in the params linearised; the encoder's 0
    equilibrium: np.ndarray  # (n_s,) s*
    outputs: np.ndarray  # (n_c,) v* = w*: every channel's value at the equilibrium
    theta1: float  # the operating point's θ1d (rad)
    force: float  # and f_d (N)


class _Open:
    """Channels opened: each read returns the external w, each write is recorded in `written`."""

    def __init__(self, reads: dict):
        self.reads, self.written = reads, {}

    def delay(self, name, buffer, k, value, delay, dt, read_first=False, adjoint="transpose"):
        self.written[_LINE_OF[name]] = value
        return self.reads[_LINE_OF[name]], buffer

    def tap(self, name, value):
        self.written[name] = value
        return self.reads[name]


class NoEquilibrium(ValueError):
    """The loop does not come to rest at the operating point (Newton's method did not converge):
    an outcome of the gains, not bad input."""


def operating_point(config: Config, params: Params, theta1: float | None = None, force: float | None = None) -> tuple[Config, Params]:
    """The Config and Params of the equilibrium: the position reference held at θ1d = theta1
    (default: the reference's offset, the centre of its swing), f_d = force (default 0 N, the
    reference's mean), no disturbance, no load, exact sensors (bias and noise are not operating
    conditions), the leg started at rest at θ1d. Every delay line exists (a zero delay where the
    run has none), so that every channel can be broken. ValueError for an operating point on the
    kinematic singularity or a scheme that re-plans (rhmpc)."""
    if config.scheme == "rhmpc":
        raise InputError("scheme 'rhmpc' re-plans every control interval (a periodic, piecewise-affine controller): "
                         "it has no linearisation about an equilibrium; choose mpc, smc, ladrc, ladrc4 or sp")  # fmt: skip
    theta1 = float(params.reference.offset) if theta1 is None else _finite("operating point θ1", theta1)
    force = 0.0 if force is None else _finite("operating force", force)
    if abs(math.sin(theta1)) < config.s_min:
        raise InputError(f"operating point θ1 = {theta1!r} rad is on the kinematic singularity (|sin θ1| = {abs(math.sin(theta1)):.3g} "
                         f"< s_min = {config.s_min}, MODEL.md §3): the force is not observable there; choose |sin θ1| ≥ {config.s_min}")  # fmt: skip
    lconfig, lparams = _operating(config, params, theta1, force)
    validate(lconfig, lparams)
    return lconfig, strongly_typed(lparams)


def _operating(config: Config, params: Params, theta1: float, force: float) -> tuple[Config, Params]:
    """`operating_point` without its checks: traceable in params (theta1 and force are numbers)."""
    lconfig = dataclasses.replace(
        config, disturbance="none", sensor_errors=False, load_step=False, sensor_delay_varies=False,
        max_delay=max(config.max_delay, config.dt) if config.scheme in LADRC_SCHEMES else 0.0,
    )  # fmt: skip
    dtype = jnp.asarray(params.x0).dtype
    constant = ReferenceParams(*(jnp.asarray(v, dtype) for v in (theta1, 0.0, 0.0, force, 0.0)))
    disturbance = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), default_disturbance())
    lparams = params._replace(
        reference=constant, disturbance=disturbance, x0=jnp.asarray([theta1, 0.0], dtype),
        encoder_bias=jnp.zeros((), dtype), noise=jax.tree_util.tree_map(jnp.zeros_like, params.noise),
    )  # fmt: skip
    return lconfig, lparams


def _finite(name: str, value) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r} must be a number") from None
    if not math.isfinite(out):
        raise InputError(f"{name} = {value!r} must be finite")
    return out


def _template(config: Config, params: Params):
    """The loop's initial state at the operating point, its delay lines cut to one dummy sample,
    and the (precomputed constants, references) the step takes. The LESO starts bumpless with zero
    offsets: at rest where the leg is, the Newton iteration's first guess."""
    key = jax.random.PRNGKey(0)
    pre = _precompute(config, params, key)
    guess_config, guess_params = config, params
    if config.scheme in LADRC_SCHEMES:
        guess_config = dataclasses.replace(config, z0_mode="bumpless")
        guess_params = params._replace(gains=params.gains._replace(z0=jnp.zeros_like(params.gains.z0)))
    state = _initial_state(guess_config, guess_params, pre)
    dummy = {name: jnp.zeros((1,), params.x0.dtype) for name in BUFFERS if getattr(state, name).shape[0]}
    return state._replace(**dummy), pre


def _flatten(state) -> jax.Array:
    leaves = [leaf for name in _STATE_FIELDS for leaf in getattr(state, name)]
    return jnp.stack(leaves)


def _unflatten(template, vector: jax.Array):
    i, parts = 0, {}
    for name in _STATE_FIELDS:
        n = len(getattr(template, name))
        parts[name] = tuple(vector[i + j] for j in range(n))
        i += n
    return template._replace(**parts)


def _state_names(template) -> tuple:
    names = []
    for name in _STATE_FIELDS:
        n = len(getattr(template, name))
        if name == "z":
            names += [f"ẑ{i + 1}" for i in range(n)]
        else:
            names += list(_STATE_NAMES[name][:n])
    return tuple(names)


def channel_names(config: Config) -> tuple:
    """The channels of `config`'s loop at its operating point (`operating_point`'s Config, whose
    LADRC schemes always have the sensor delay line), in the order of CHANNELS."""
    from legjax.delay import buffer_length

    names = ()
    if config.scheme in LADRC_SCHEMES:
        names += ("measurement",) + (("predictor",) if config.scheme == "sp" else ())
        names += ("control",) if buffer_length(config.max_control_delay, config.dt) else ()
        names += ("command",)
    return names + ("encoder",)


def _open_step(config: Config, params: Params):
    """(step, s0, channel names): step(s, w, r) → (s⁺, v), the opened one-step map at the
    operating point, r a step of the position reference."""
    template, pre = _template(config, params)
    k = jnp.zeros((), jnp.int32)

    def inputs(r):
        ref = reference(params.reference._replace(offset=params.reference.offset + r), jnp.zeros_like(r))
        return (k, ref)

    names = channel_names(config)

    def step(s, w, r):
        channels = _Open(dict(zip(names, (w[i] for i in range(len(names))))))
        new, _ = _step(config, params, pre, _unflatten(template, s), inputs(r), channels)
        return _flatten(new), jnp.stack([channels.written[c] for c in names])

    return step, _flatten(template), names, _state_names(template)


def linearize(config: Config, params: Params, theta1: float | None = None, force: float | None = None, *,
              tol: float = 1e-11, max_iter: int = 50) -> Linearization:  # fmt: skip
    """Linearise `config`'s closed loop with `params` about the equilibrium at θ1d = theta1,
    f_d = force (`operating_point`). The equilibrium is found by Newton's method on the opened map
    with every channel closed at its equilibrium value (w = v: a constant signal is its own delayed
    copy). ValueError if Newton does not converge (the loop has no equilibrium there, or the
    controller diverges)."""
    lconfig, lparams = operating_point(config, params, theta1, force)
    step, s0, names, states = _open_step(lconfig, lparams)
    n_s, n_c = s0.shape[0], len(names)

    def residual(u):
        s, w = u[:n_s], u[n_s:]
        s_next, v = step(s, w, jnp.zeros((), u.dtype))
        return jnp.concatenate([s_next - s, v - w])

    newton = jax.jit(lambda u: (residual(u), jax.jacfwd(residual)(u)))
    _, v0 = jax.jit(step)(s0, jnp.zeros((n_c,), s0.dtype), jnp.zeros((), s0.dtype))
    u = np.concatenate([np.asarray(s0), np.asarray(v0)])
    for _ in range(max_iter):
        r, J = (np.asarray(a) for a in newton(jnp.asarray(u)))
        du = np.linalg.lstsq(J, -r, rcond=None)[0]
        u = u + du
        if np.all(np.isfinite(u)) and np.max(np.abs(du) / (1.0 + np.abs(u))) < tol:
            break
    r, J = (np.asarray(a) for a in newton(jnp.asarray(u)))
    if not (np.all(np.isfinite(u)) and np.max(np.abs(r) / (1.0 + np.abs(u))) < 1e3 * tol):
        raise NoEquilibrium(f"no equilibrium of scheme {config.scheme!r} at θ1 = {float(lparams.reference.offset)!r} rad "
                         f"(Newton's residual {np.max(np.abs(r)):.3g} after {max_iter} iterations): the loop does not come to rest there")  # fmt: skip
    s_eq, w_eq = u[:n_s], u[n_s:]
    jac = jax.jit(jax.jacfwd(step, argnums=(0, 1, 2)))(jnp.asarray(s_eq), jnp.asarray(w_eq), jnp.zeros((), s0.dtype))
    (A, B, E), (C, D, F) = ((np.asarray(a) for a in part) for part in jac)
    delays = np.array([float(getattr(lparams, _DELAY_FIELDS[c])) if c in _DELAY_FIELDS else 0.0 for c in names])
    return Linearization(A, B, C, D, E, F, lconfig.dt, states, names, delays, s_eq, w_eq,
                         float(lparams.reference.offset), float(lparams.reference.force_amplitude))  # fmt: skip


def default_break(lin_or_config) -> str:
    """Where `margins` breaks the loop by default: at the outer measurement for the LADRC schemes
    (where the paper's delay sits), at the θ1 encoder for mpc and smc."""
    channels = lin_or_config.channels if isinstance(lin_or_config, Linearization) else None
    if channels is not None:
        return "measurement" if "measurement" in channels else "encoder"
    return "measurement" if lin_or_config.scheme in LADRC_SCHEMES else "encoder"



def _channel_delays(lin: Linearization, delays: dict | None) -> np.ndarray:
    out = lin.delays.copy()
    for name, value in (delays or {}).items():
        if name not in lin.channels:
            raise InputError(f"channel {name!r} is not in this loop; its channels are {lin.channels}")
        if name in _UNDELAYED and float(value) != 0.0:
            raise InputError(f"channel {name!r} is a tap without a delay line: its delay is 0, not {value!r}")
        out[lin.channels.index(name)] = float(value)
    return out



def _channel_index(lin: Linearization, break_at: str | None) -> int:
    name = default_break(lin) if break_at is None else break_at
    if name not in lin.channels:
        raise InputError(f"break_at={name!r}: this loop's channels are {lin.channels}")
    return lin.channels.index(name)
