"""What a rollout is: the static `Config` (shapes, modes, step counts) and the traced `Params`.

Following MJX's rule, everything that may change without recompiling is a `jax.Array` leaf of
`Params` (gains, plant parameters, delays in seconds, disturbance amplitudes, initial state);
the scheme, LADRC order N, dt, the number of steps and buffer lengths live in `Config`.
Both are checked here, before anything is traced, and every error names the value and what is
allowed.
"""

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from legjax.controllers.ladrc import LADRCSMCGains, table2_ladrc_smc
from legjax.controllers.mpc import MPCGains, table2_mpc
from legjax.controllers.rhmpc import QP_SOLVERS, RHMPCGains, Settings, default_rhmpc
from legjax.controllers.smc import SMCGains, table2_smc
from legjax.controllers.smith_predictor import PREDICTORS
from legjax.discretize import DISCRETIZATIONS
from legjax.disturbance import DISTURBANCES, DisturbanceParams, default_disturbance, uniform_draws
from legjax.noise import NoiseParams, no_noise
from legjax.plant import PlantParams, default_plant
from legjax.reference import ReferenceParams, default_reference
from legjax.sensor import SensorParams, default_sensor

SCHEMES = ("mpc", "smc", "ladrc", "ladrc4", "sp", "rhmpc")
PAPER_NAMES = {
    "mpc": "MPC (Eqs. 13-17)",
    "smc": "SMC (Eqs. 18-19)",
    "ladrc": "LADRC-SMC, N = 2 (Eq. 28)",
    "ladrc4": "LADRC-SMC, N = 4, sensor + delay, no predictor (Eq. 31, CE)",
    "sp": "LADRC-SMC-SP (Eq. 31, CD)",
    "rhmpc": "receding-horizon MPC (not in the paper)",
}
LADRC_SCHEMES = ("ladrc", "ladrc4", "sp")
SMC_REFERENCES = ("setpoint", "feedforward")
FORCE_SENSORS = ("ideal", "delay", "lowpass")
OUTER_FEEDBACK = ("on", "cut")
FORCE_LAWS = ("proportional", "integral")
Z0_MODES = ("absolute", "relative", "bumpless")
_DELAY_SCHEMES = ("ladrc4", "sp")  # the paper's third group: sensor, 2 s delay, saturation


@dataclasses.dataclass(frozen=True)
class Config:
    """Static description of a rollout. Fields left as None take the scheme's paper defaults.

    scheme: one of SCHEMES.
    disturbance: 'none' | 'step' | 'uniform' | 'pulse'.
    T, dt: horizon and step (s); T must be a whole number of steps.
    saturation: clip joint torques at ±torque_limit (default: on for ladrc4 and sp; always on for rhmpc).
    predictor: 'oracle' | 'model' Smith predictor (sp only).
    order: the LADRC (LESO) order N of ladrc, ladrc4 and sp (default 2 for ladrc, 4 for ladrc4 and
      sp); None for mpc, smc and rhmpc, which have no LESO (the only value they take).
    sensor: S(s) of Eq. (30) in the outer measurement path (default: on for ladrc4 and sp).
    max_delay: capacity (s) of the sensor and predictor delay lines; delays up to it can be swept
      without recompiling (default 2.0 for ladrc4 and sp, else 0: no delay line).
    max_control_delay: capacity (s) of the control delay line between LADRC and SMC (default 0).
    leso: LESO discretisation, 'zoh' (exact) or 'euler'.
    smc_reference: how the SMC treats the LADRC's command θ1d*: 'setpoint' (θ̇1d* = θ̈1d* = 0)
      or 'feedforward' (the outer reference's analytic derivatives).
    s_min: regular set |sin θ1| ≥ s_min for the force metrics (MODEL.md §3).
    force_sensor: the contact-force measurement the controllers feed back: 'ideal' (the paper's:
      the force of the same instant, an exactly solved algebraic loop), 'delay' (the sample of the
      previous step) or 'lowpass' (a first-order filter of bandwidth `Params.force_bandwidth`,
      sampled once per step, so also one step late); docs/model.md.
    mpc_horizon, mpc_moves, mpc_interval, qp_iterations: the receding-horizon MPC (rhmpc only): H
      prediction intervals of Δt_c = mpc_interval seconds (a whole number of steps dt, the torque
      held over each), N_u = mpc_moves free moves (interval i applies move min(i, N_u − 1)), and
      the solver iterations of each interval's QP (`legjax.controllers.rhmpc`). qp_solver:
      'boxosqp' (jaxopt, warm-started ADMM; the default, chosen by measurement) or 'qpax'
      (interior point; needs `pip install qpax`; docs/performance.md, "rhmpc").
    min_hold: shortest sample-and-hold period (s) of the uniform disturbance that the rollout draws
      for: it draws ⌊T/min_hold⌋ + 1 intervals up front, and `DisturbanceParams.hold_time` may be any
      traced value ≥ min_hold (default 0.1 s, the Simulink block's sample time).
    sensor_errors: the sensors of MODEL.md §9: the inner loop sees θ1 + `Params.encoder_bias`, and
      every sensor has white noise of σ `Params.noise` (`legjax.noise`; the unit normals are drawn
      up front from the key). False (the paper's): exact measurements, and the rollout's program
      is the one without them, bit for bit; a bias or σ ≠ 0 is then refused.
    load_step: add the load step `DisturbanceParams.load` from `load_time` on (MODEL.md §9); False
      (the paper's): no load step, and a load ≠ 0 is refused.
    force_law: the SMC's force law: 'proportional' (Eq. 19, the paper's) or 'integral' (adds
      K_i ξ, ξ̇ = f_d − f_m on the regular set; `legjax.controllers.smc`). Schemes with an SMC only.
    smith_filter: the filtered Smith predictor (sp only): the correction y − ŷ(t − D') passes a
      first-order lowpass of time constant `gains.Tf` before it reaches the LESO
      (`controllers.smith_predictor.filtered_correction`); False (the paper's): none.
    outer_feedback: 'on', or 'cut' (sp only): the LESO sees only the predictor's ŷ, never the
      delayed measurement y (the ablation of docs/tuning.md: what the delayed feedback is worth).
    z0_mode: the LESO's initial state: 'absolute' (the paper's ẑ(0) = z0) or 'relative'
      (ẑ1(0) = y(0) + z0_1, the LESO's first measurement plus an offset; ẑ_i(0) = z0_i for i ≥ 2),
      which generalises over initial states (MODEL.md §9); 'bumpless' is 'relative' with
      ẑ_{N+1}(0) moved so that the first θ1d* equals y(0) (`rollout._bumpless_z0`): the SMC
      starts with no position error, whatever the initial state and reference.
    sensor_delay_varies: the true sensor delay `Params.sensor_delay` differs between the rollouts
      of a vmapped batch (scenario families, delay mismatch): lays the sensor delay line out for a
      per-rollout read (`legjax.delay`, `read_first`), 4x faster for the forward-mode tuning
      gradient and slower where the delay is shared. The values are the same either way.
    """

    scheme: str
    disturbance: str = "uniform"
    T: float = 30.0
    dt: float = 1e-3
    saturation: bool | None = None
    predictor: str = "oracle"
    order: int | None = None
    sensor: bool | None = None
    max_delay: float | None = None
    max_control_delay: float = 0.0
    leso: str = "zoh"
    smc_reference: str = "setpoint"
    s_min: float = 0.05
    min_hold: float = 0.1
    force_sensor: str = "ideal"
    mpc_horizon: int = 10
    mpc_moves: int = 3
    mpc_interval: float = 0.01
    qp_iterations: int = 25
    qp_solver: str = "boxosqp"
    sensor_errors: bool = False
    load_step: bool = False
    force_law: str = "proportional"
    outer_feedback: str = "on"
    z0_mode: str = "absolute"
    smith_filter: bool = False
    sensor_delay_varies: bool = False

    def __post_init__(self):
        _one_of("scheme", self.scheme, SCHEMES)
        _one_of("disturbance", self.disturbance, DISTURBANCES)
        _one_of("predictor", self.predictor, PREDICTORS)
        _one_of("leso", self.leso, DISCRETIZATIONS)
        _one_of("smc_reference", self.smc_reference, SMC_REFERENCES)
        _one_of("force_sensor", self.force_sensor, FORCE_SENSORS)
        _one_of("outer_feedback", self.outer_feedback, OUTER_FEEDBACK)
        _one_of("z0_mode", self.z0_mode, Z0_MODES)
        _one_of("force_law", self.force_law, FORCE_LAWS)
        for name in ("sensor_errors", "load_step", "smith_filter", "sensor_delay_varies"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name}={getattr(self, name)!r} must be True or False")
        if self.force_law != "proportional" and self.scheme in ("mpc", "rhmpc"):
            raise ValueError(f"force_law={self.force_law!r} applies only to the schemes with an SMC, not {self.scheme!r}")
        if self.outer_feedback == "cut" and self.scheme != "sp":
            raise ValueError(f"outer_feedback='cut' applies only to scheme 'sp' (the LESO then sees the predictor's ŷ alone), not {self.scheme!r}")
        if self.smith_filter and self.scheme != "sp":
            raise ValueError(f"smith_filter=True applies only to scheme 'sp' (the Smith predictor), not {self.scheme!r}")
        if self.z0_mode != "absolute" and self.scheme not in LADRC_SCHEMES:
            raise ValueError(f"z0_mode={self.z0_mode!r} applies only to the LADRC schemes {LADRC_SCHEMES} (the LESO's initial state)")
        dt, T = _positive_float("dt", self.dt), _positive_float("T", self.T)
        if dt > T:
            raise ValueError(f"dt={dt!r} must not exceed T={T!r}")
        steps = T / dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ValueError(f"T={T!r} is not a whole number of steps of dt={dt!r} (T/dt = {steps!r})")
        delayed = self.scheme in _DELAY_SCHEMES
        defaults = {
            "saturation": delayed or self.scheme == "rhmpc",
            "sensor": delayed,
            "order": table2_order(self.scheme),
            "max_delay": 2.0 if delayed else 0.0,
        }
        for name, value in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        for name in ("saturation", "sensor"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name}={getattr(self, name)!r} must be True or False")
        order = self.order
        if self.scheme not in LADRC_SCHEMES:
            if order is not None:
                raise ValueError(f"order={order!r} applies only to the LADRC schemes {LADRC_SCHEMES} (the LESO order N); "
                                 f"scheme {self.scheme!r} has no LESO: leave order None")  # fmt: skip
        elif isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 8:
            raise ValueError(f"order={order!r} must be an integer LADRC order N in 1..8")
        for name in ("max_delay", "max_control_delay"):
            _nonnegative_float(name, getattr(self, name))
        if self.scheme not in LADRC_SCHEMES and (self.max_delay > 0 or self.max_control_delay > 0 or self.sensor):
            raise ValueError(
                f"scheme={self.scheme!r} feeds back the undelayed joint state: it has no sensor or delay "
                f"path (max_delay, max_control_delay and sensor apply to {LADRC_SCHEMES})"
            )
        if self.scheme != "sp" and self.predictor != "oracle":
            raise ValueError(f"predictor={self.predictor!r} applies only to scheme 'sp'")
        s_min = _nonnegative_float("s_min", self.s_min)
        if s_min >= 1.0:
            raise ValueError(f"s_min={s_min!r} must be in [0, 1)")
        if _positive_float("min_hold", self.min_hold) < dt:
            raise ValueError(f"min_hold={self.min_hold!r} must be at least dt={dt!r}")
        self._check_mpc()

    def _check_mpc(self):
        if self.scheme != "rhmpc":
            for field in ("mpc_horizon", "mpc_moves", "mpc_interval", "qp_iterations", "qp_solver"):
                if getattr(self, field) != Config.__dataclass_fields__[field].default:
                    raise ValueError(f"{field}={getattr(self, field)!r} applies only to scheme 'rhmpc'")
            return
        for name in ("mpc_horizon", "mpc_moves", "qp_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name}={value!r} must be a positive integer")
        if self.mpc_moves > self.mpc_horizon:
            raise ValueError(f"mpc_moves={self.mpc_moves!r} must not exceed mpc_horizon={self.mpc_horizon!r} (N_u ≤ H)")
        _one_of("qp_solver", self.qp_solver, QP_SOLVERS)
        if self.qp_solver == "qpax":
            try:
                import qpax  # noqa: F401
            except ImportError:
                raise ValueError("qp_solver='qpax' needs the qpax package: pip install qpax") from None
        ratio = _positive_float("mpc_interval", self.mpc_interval) / self.dt
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ValueError(f"mpc_interval={self.mpc_interval!r} must be a whole number (≥ 1) of steps dt={self.dt!r}")
        if not self.saturation:
            raise ValueError("saturation=False does not apply to scheme 'rhmpc': its QP keeps every torque within ±torque_limit")

    @property
    def n_steps(self) -> int:
        return round(self.T / self.dt)

    @property
    def mpc_steps(self) -> int:
        """Plant steps per control interval of rhmpc."""
        return round(self.mpc_interval / self.dt)

    @property
    def mpc_settings(self) -> Settings:
        return Settings(self.mpc_horizon, self.mpc_moves, self.mpc_steps * self.dt, self.qp_iterations, self.qp_solver)

    @property
    def n_draws(self) -> int:
        """Hold intervals the uniform disturbance draws (static, from T and min_hold)."""
        return uniform_draws(self.T, self.dt, self.min_hold)


class Params(NamedTuple):
    """Every traced input of a rollout; each field is an array leaf (or a NamedTuple of them).

    gains: MPCGains | SMCGains | LADRCSMCGains | RHMPCGains, per scheme.
    plant: the simulated (true) leg. nominal: the leg the controllers and the predictor assume.
    x0: (2,) initial (θ1, θ̇1), rad and rad/s.
    reference, disturbance: see their modules.
    sensor: the real sensor S; predictor_sensor: the predictor's model S'.
    sensor_delay (D^s), predictor_delay (D'^s), control_delay (D^c): seconds.
    torque_limit: motor saturation (N·m).
    force_bandwidth: ω_f (rad/s) of the 'lowpass' force sensor (Config.force_sensor).
    encoder_bias: b (rad) added to θ1 as the inner loop (SMC, MPC, rhmpc) and the model predictor's
      initial state see it; the outer sensor measures the true θ1 (MODEL.md §9).
    noise: σ of each sensor's white noise (`legjax.noise`). Both need Config.sensor_errors.
    """

    gains: Any
    plant: PlantParams
    nominal: PlantParams
    x0: jax.Array
    reference: ReferenceParams
    disturbance: DisturbanceParams
    sensor: SensorParams
    predictor_sensor: SensorParams
    sensor_delay: jax.Array
    predictor_delay: jax.Array
    control_delay: jax.Array
    torque_limit: jax.Array
    force_bandwidth: jax.Array = 200.0
    encoder_bias: jax.Array = 0.0
    noise: NoiseParams = NoiseParams()


def table2_order(scheme: str) -> int | None:
    """Table 2's LESO order N of a LADRC scheme (2 for ladrc, 4 for ladrc4 and sp); None for the others."""
    if scheme not in LADRC_SCHEMES:
        return None
    return 2 if scheme == "ladrc" else 4


def strongly_typed(tree):
    """`tree` with every leaf a strongly typed array of its own dtype.

    jnp.asarray(2.0) is *weakly* typed, while gains decoded by the tuner or read from a file are
    not, and jit keys its cache on weak types: the same program would compile once for Table 2's
    leaves and again for the tuned ones (measured: every metrics program of the main job twice)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)


def table2_gains(scheme: str, order: int | None = None):
    """The paper's hand-tuned gains (Table 2) for a scheme; rhmpc, not in the paper, has hand-set weights.
    order: the LESO order N of a LADRC scheme (default Table 2's); the other schemes ignore it."""
    _one_of("scheme", scheme, SCHEMES)
    if scheme == "rhmpc":
        return strongly_typed(default_rhmpc())
    if scheme == "mpc":
        return strongly_typed(table2_mpc())
    if scheme == "smc":
        return strongly_typed(table2_smc())
    return strongly_typed(table2_ladrc_smc(order if order is not None else table2_order(scheme)))


def default_params(config: Config) -> Params:
    """Table 2 gains and the MODEL.md defaults for `config`'s scheme (every leaf strongly typed)."""
    return strongly_typed(_default_params(config))


def _default_params(config: Config) -> Params:
    delay = jnp.asarray(2.0 if config.scheme in _DELAY_SCHEMES else 0.0)
    return Params(
        gains=table2_gains(config.scheme, config.order),
        plant=default_plant(),
        nominal=default_plant(),
        x0=jnp.asarray([1.5, 0.0]),
        reference=default_reference(),
        disturbance=default_disturbance(),
        sensor=default_sensor(),
        predictor_sensor=default_sensor(),
        sensor_delay=delay,
        predictor_delay=delay,
        control_delay=jnp.asarray(0.0),
        torque_limit=jnp.asarray(200.0),
        force_bandwidth=jnp.asarray(200.0),
        encoder_bias=jnp.asarray(0.0),
        noise=no_noise(),
    )


# ---------------------------------------------------------------------------------------------
# Gains as plain mappings (gains files, tuning).

_GAIN_TYPES = {"mpc": MPCGains, "smc": SMCGains, "ladrc": LADRCSMCGains, "ladrc4": LADRCSMCGains, "sp": LADRCSMCGains,
               "rhmpc": RHMPCGains}  # fmt: skip
_NONNEGATIVE_GAINS = ("Ki", "Tf")
_POSITIVE_GAINS = ("Kp", "Kf", "Delta", "omega_o", "omega_c", "b0", "k1", "k2", "k3", "q_theta", "q_dtheta", "q_f", "r_dtau")
# Gains a gains file may leave out, with the value that reproduces files written before they
# existed: k_ff = 0 is the paper's set-point mode, k_pv = 0 the paper's Smith predictor (Eq. 30).
# K_i = 0 is the paper's proportional force law (Eq. 19), k_rf = 0 the LADRC law of Eq. (27).
_OPTIONAL_GAINS = {scheme: {"k_ff": 0.0, "k_pv": 0.0, "Ki": 0.0, "Tf": 0.0, "k_rf": 0.0} for scheme in ("ladrc", "ladrc4", "sp")}
_OPTIONAL_GAINS["smc"] = {"Ki": 0.0}


def gain_names(scheme: str) -> tuple[str, ...]:
    _one_of("scheme", scheme, SCHEMES)
    return _GAIN_TYPES[scheme]._fields


def gains_to_dict(gains) -> dict[str, float | list[float]]:
    """JSON-ready {name: number or list}."""
    return {name: np.asarray(value).tolist() for name, value in gains._asdict().items()}


def gains_from_dict(scheme: str, values: dict, order: int | None = None):
    """Build the scheme's gains from a mapping; every name must be present and none unknown."""
    names = gain_names(scheme)
    if not isinstance(values, dict):
        raise ValueError(f"gains must be a mapping of {list(names)}, got {type(values).__name__}")
    unknown = sorted(set(values) - set(names))
    optional = _OPTIONAL_GAINS.get(scheme, {})
    missing = [n for n in names if n not in values and n not in optional]
    if unknown:
        raise ValueError(f"unknown gain(s) {unknown} for scheme {scheme!r}; allowed: {list(names)}")
    if missing:
        raise ValueError(f"missing gain(s) {missing} for scheme {scheme!r}; a gains file gives all of {list(names)}")
    template = table2_gains(scheme, order)
    fields = {}
    for name in names:
        value = values.get(name, optional.get(name))
        try:
            if not _numeric(value):  # np.asarray would read "140" or True as a number
                raise TypeError
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"gain {name}={value!r} is not a number or a list of numbers") from None
        fields[name] = jnp.asarray(array)
    gains = type(template)(**fields)
    _check_gains(scheme, gains, order)
    return gains


# ---------------------------------------------------------------------------------------------
# Validation


def _numeric(value) -> bool:
    """A number (not a bool or a string), or a (nested) list of them, or an array of numbers."""
    if isinstance(value, (list, tuple)):
        return all(_numeric(v) for v in value)
    if isinstance(value, (np.ndarray, jax.Array)):
        return value.dtype.kind in "iuf"
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _one_of(name: str, value, allowed):
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name}={value!r} is not one of {list(allowed)}")


def _as_float(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}={value!r} must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r} must be finite")
    return value


def _positive_float(name: str, value) -> float:
    value = _as_float(name, value)
    if value <= 0.0:
        raise ValueError(f"{name}={value!r} must be > 0")
    return value


def _nonnegative_float(name: str, value) -> float:
    value = _as_float(name, value)
    if value < 0.0:
        raise ValueError(f"{name}={value!r} must be ≥ 0")
    return value


def _leaf(name: str, value, shape: tuple[int, ...]) -> np.ndarray | None:
    """Check a leaf's shape; return its concrete value, or None inside a transformation."""
    if isinstance(value, jax.core.Tracer):
        if value.shape != shape:
            raise ValueError(f"{name} has shape {value.shape}, expected {shape}")
        return None
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} is not numeric") from None
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}, expected {shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}={array.tolist()!r} must be finite (no NaN or Inf)")
    return array


def _check_gains(scheme: str, gains, order: int | None):
    expected = _GAIN_TYPES[scheme]
    if not isinstance(gains, expected):
        raise ValueError(f"gains of type {type(gains).__name__} do not fit scheme {scheme!r}; expected {expected.__name__}")
    if order is None:
        order = table2_order(scheme)
    shapes = {"Kp": (2,)} if order is None else {"Kp": (2,), "z0": (order + 1,)}  # z0: the LESO's N + 1 states
    for name, value in gains._asdict().items():
        array = _leaf(f"gain {name}", value, shapes.get(name, ()))
        if array is not None and name in _POSITIVE_GAINS and np.any(array <= 0.0):
            raise ValueError(f"gain {name}={array.tolist()!r} must be > 0")
        if array is not None and name in _NONNEGATIVE_GAINS and np.any(array < 0.0):
            raise ValueError(f"gain {name}={array.tolist()!r} must be ≥ 0 (0: the paper's proportional force law)")
        if array is not None and name == "k_ff" and not 0.0 <= float(array) <= 1.0:
            raise ValueError(f"gain k_ff={float(array)!r} must be in [0, 1] (0: set-point mode, 1: full feedforward)")
        if array is not None and name == "k_rf" and not 0.0 <= float(array) <= 1.0:
            raise ValueError(f"gain k_rf={float(array)!r} must be in [0, 1] (0: Eq. 27's set-point law, 1: the reference's derivatives fed forward)")
        if array is not None and name == "k_pv" and not 0.0 <= float(array) <= 1.0:
            raise ValueError(f"gain k_pv={float(array)!r} must be in [0, 1] (0: the predictor outputs S'(θ̂1), 1: θ̂1)")
        if array is not None and name == "k_pv" and scheme != "sp" and float(array) != 0.0:
            raise ValueError(f"gain k_pv={float(array)!r} is the Smith predictor's output weight; scheme {scheme!r} has no predictor, so it must be 0")


def validate(config: Config, params: Params) -> None:
    """Check `params` against `config`; raises ValueError naming the offending field.

    Inside jit/vmap/grad the values are tracers: shapes are still checked, values are not.
    """
    if not isinstance(config, Config):
        raise ValueError(f"config must be a legjax.Config, got {type(config).__name__}")
    if not isinstance(params, Params):
        raise ValueError(f"params must be a legjax.Params, got {type(params).__name__}")
    _check_gains(config.scheme, params.gains, config.order)
    for which in ("plant", "nominal"):
        plant = getattr(params, which)
        p = _leaf(f"{which}.p", plant.p, (5,))
        g = _leaf(f"{which}.g", plant.g, ())
        l = _leaf(f"{which}.l", plant.l, ())
        if p is not None and np.any(p[:3] <= 0):
            raise ValueError(f"{which}.p={p.tolist()!r}: inertial parameters p1, p2, p3 must be > 0")
        if p is not None and p[0] + p[1] <= 2.0 * p[2]:
            raise ValueError(f"{which}.p={p.tolist()!r} needs p1 + p2 > 2·p3, so that M_L = LᵀML > 0 for every θ")
        if g is not None and g < 0:
            raise ValueError(f"{which}.g={float(g)!r} must be ≥ 0")
        if l is not None and l <= 0:
            raise ValueError(f"{which}.l={float(l)!r} must be > 0")
    _leaf("x0", params.x0, (2,))
    for name in ReferenceParams._fields:
        _leaf(f"reference.{name}", getattr(params.reference, name), ())
    _leaf("disturbance.amplitude", params.disturbance.amplitude, (2,))
    step_time = _leaf("disturbance.step_time", params.disturbance.step_time, ())
    hold = _leaf("disturbance.hold_time", params.disturbance.hold_time, ())
    if step_time is not None and step_time < 0:
        raise ValueError(f"disturbance.step_time={float(step_time)!r} must be ≥ 0")
    if hold is not None and hold < config.dt:
        raise ValueError(f"disturbance.hold_time={float(hold)!r} must be at least dt={config.dt!r}")
    if hold is not None and config.disturbance == "uniform" and hold < config.min_hold * (1 - 1e-12):
        raise ValueError(
            f"disturbance.hold_time={float(hold)!r} is shorter than Config.min_hold={config.min_hold!r}, the hold "
            "period the uniform disturbance's draws were sized for; pass Config(min_hold=...) as short as the hold"
        )
    for which in ("sensor", "predictor_sensor"):
        c = _leaf(f"{which}.c", getattr(params, which).c, (4,))
        if c is not None and np.any(c <= 0):
            raise ValueError(f"{which}.c={c.tolist()!r}: the coefficients c1..c4 of Eq. (30) must be > 0")
    bias = _leaf("encoder_bias", params.encoder_bias, ())
    if bias is not None and bias != 0 and not config.sensor_errors:
        raise ValueError(f"encoder_bias={float(bias)!r} needs Config(sensor_errors=True); without it the encoders are exact")
    for name in NoiseParams._fields:
        sigma = _leaf(f"noise.{name}", getattr(params.noise, name), ())
        if sigma is not None and sigma < 0:
            raise ValueError(f"noise.{name}={float(sigma)!r} must be ≥ 0 (a standard deviation)")
        if sigma is not None and sigma != 0 and not config.sensor_errors:
            raise ValueError(f"noise.{name}={float(sigma)!r} needs Config(sensor_errors=True); without it the sensors are noise-free")
    ki = getattr(params.gains, "Ki", None)
    if ki is not None and not isinstance(ki, jax.core.Tracer) and float(np.asarray(ki)) != 0 and config.force_law != "integral":
        raise ValueError(f"gain Ki={float(np.asarray(ki))!r} needs Config(force_law='integral'); the paper's law (Eq. 19) has no integral term")
    tf = getattr(params.gains, "Tf", None)
    if tf is not None and not isinstance(tf, jax.core.Tracer) and float(np.asarray(tf)) != 0 and not config.smith_filter:
        raise ValueError(f"gain Tf={float(np.asarray(tf))!r} needs Config(smith_filter=True) (scheme 'sp'): without it the Smith predictor is unfiltered")
    load = _leaf("disturbance.load", params.disturbance.load, (2,))
    if load is not None and np.any(load != 0) and not config.load_step:
        raise ValueError(f"disturbance.load={load.tolist()!r} needs Config(load_step=True); without it there is no load step")
    _leaf("disturbance.load_time", params.disturbance.load_time, ())
    limit = _leaf("torque_limit", params.torque_limit, ())
    if limit is not None and limit <= 0:
        raise ValueError(f"torque_limit={float(limit)!r} must be > 0 N·m")
    bandwidth = _leaf("force_bandwidth", params.force_bandwidth, ())
    if bandwidth is not None and bandwidth <= 0:
        raise ValueError(f"force_bandwidth={float(bandwidth)!r} must be > 0 rad/s")
    capacities = {
        "sensor_delay": ("max_delay", config.max_delay),
        "predictor_delay": ("max_delay", config.max_delay),
        "control_delay": ("max_control_delay", config.max_control_delay),
    }
    for name, (cap_name, cap) in capacities.items():
        value = _leaf(name, getattr(params, name), ())
        if value is None:
            continue
        if value < 0:
            raise ValueError(f"{name}={float(value)!r} s must be ≥ 0")
        if value > config.T:
            raise ValueError(f"{name}={float(value)!r} s is longer than the horizon T={config.T!r} s")
        if value > cap + 1e-12:
            raise ValueError(f"{name}={float(value)!r} s exceeds Config.{cap_name}={cap!r} s, the delay line's capacity")
