"""What a rollout is: the static `Config` (shapes, modes, step counts) and the traced `Params`.

Following MJX's rule, everything that may change without recompiling is a `jax.Array` leaf of
`Params` (gains, plant parameters, delays in seconds, disturbance amplitudes, initial state);
the scheme, LADRC order N, dt, the number of steps and buffer lengths live in `Config`, which
checks itself when built. `legjax.validation.validate` checks a `Params` against its `Config`
and `legjax.gains` builds and checks the gains; every error names the value and what is allowed.
"""

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from legjax.checks import InputError, nonnegative_float, one_of, positive_float
from legjax.controllers.rhmpc import QP_SOLVERS, Settings
from legjax.controllers.smith_predictor import PREDICTORS
from legjax.discretize import DISCRETIZATIONS
from legjax.disturbance import DISTURBANCES, DisturbanceParams, default_disturbance, uniform_draws
from legjax.gains import LADRC_SCHEMES, PAPER_NAMES, SCHEMES, strongly_typed, table2_gains, table2_order
from legjax.noise import NoiseParams, no_noise
from legjax.plant import PlantParams, default_plant
from legjax.reference import ReferenceParams, default_reference
from legjax.sensor import SensorParams, default_sensor

# SCHEMES, PAPER_NAMES and LADRC_SCHEMES are defined with the gains (legjax.gains) and belong to a Config too.
__all__ = ["DELAY_SCHEMES", "LADRC_SCHEMES", "PAPER_NAMES", "SCHEMES", "Config", "Params", "default_params"]

SMC_REFERENCES = ("setpoint", "feedforward")
FORCE_SENSORS = ("ideal", "delay", "lowpass")
OUTER_FEEDBACK = ("on", "cut")
FORCE_LAWS = ("proportional", "integral")
FORCE_REFERENCES = ("direct", "matched")
FORCE_SAMPLES = ("all", "regular")
Z0_MODES = ("absolute", "relative", "bumpless")
DELAY_ADJOINTS = ("transpose", "history")  # how reverse mode differentiates the delay lines (legjax.delay)
DELAY_SCHEMES = ("ladrc4", "sp")  # the paper's third group: sensor, 2 s delay, saturation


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
      (interior point; needs `pip install qpax`; docs/performance.md, "rhmpc"). mpc_offset_free:
      the prediction model adds a joint-torque disturbance estimate d̂, corrected every interval
      from the measured velocity with the gain `RHMPCGains.k_d` (`legjax.controllers.rhmpc`), so
      that a constant load leaves no steady θ1 error; False: no estimate, the program without it.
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
    force_reference: what the SMC's force feedback compares the sampled force f_m with: 'direct'
      (f_d itself, the paper's) or 'matched' (f̄_d, f_d passed through the force sensor's own model,
      one step late and for 'lowpass' filtered at `Params.force_bandwidth`, so that f_m = f̄_d
      exactly when f = f_d: without it the loop tracks the sensor's lag, f − f_d ≈ ḟ_d/ω_f;
      docs/model.md). The feedforward f_d is unchanged. With the ideal sensor the model is the
      identity and 'matched' is 'direct'. Schemes with an SMC only.
    force_samples: which of the sampled force sensor's samples the integral law feeds back: 'all'
      (every one) or 'regular': a share 1 − v of each sample is replaced, in the controller's copy
      of the reading, by the force reference through the sensor's model, v the smooth regular-set
      weight of θ1 at the sample's instant with s_min halved (0 below |sin θ1| = s_min/4, 1 beyond
      3·s_min/4: the samples taken while the feedback's gate is shut), so that the rigid model's
      1/sin θ1 spike near the singularity does not linger in a lowpass reading after the gate
      reopens (`inner_loop.cleaned_reading`, docs/model.md). force_law='integral' only; with the
      ideal sensor (no memory) 'regular' is 'all'.
    command_scaling: the controller scales its joint-torque command by s = min(1, τ_max / max_j
      |τ_j|) before the motors, keeping its direction, so that their clip of each joint on its own
      (which lets part of the force term Jᵀ f†, otherwise off the leg's motion, move the leg) never
      acts (`force_loop.sampled_force_loop`, docs/model.md); False (the paper's): the clip alone.
      Acts under a sampled force sensor with the torque limit on; with the ideal sensor (whose loop
      is solved over the clip's patterns) or without the limit it does nothing, so that a gains
      file tuned with it replays there unchanged. The torque metrics report the command before the
      scaling.
    force_decoupling: the SMC takes out of its force command the force that its own motion terms
      cause in the controller's model: f† −= w·n·(K_p L + C L) r1/(J Jᵀ), n = J (I − M L Lᵀ /
      LᵀML) the force row of Eqs. (5), (8), w the regular-set weight of `inner_loop.force_weight`
      (0 near sin θ1 = 0, where n/(J Jᵀ) grows as 1/sin θ1; with s_min = 0, w ≡ 1 and the division
      is floored instead). Eq. (19)'s M L θ̈r, C L θ̇1 and G cause no force in the model (n·M L = 0)
      or cancel the load, but K_p L r1 and C L (θ̇r − θ̇1) = C L r1 do: without it the force error at the start-up is the position error's K_p L r1 through n,
      which K_f (bounded near 10 under a sampled sensor) corrects only by 1/(1 + K_f)
      (`legjax.controllers.smc`, docs/model.md). False (the paper's): Eq. (19) as written. Schemes
      with an SMC only.
    smith_filter: the filtered Smith predictor (sp only): the correction y − ŷ(t − D') passes a
      first-order lowpass of time constant `gains.Tf` before it reaches the LESO
      (`controllers.smith_predictor.filtered_correction`); False (the paper's): none.
    outer_feedback: 'on', or 'cut' (sp only): the LESO sees only the predictor's ŷ, never the
      delayed measurement y (the ablation of docs/tuning.md: what the delayed feedback is worth).
    z0_mode: the LESO's initial state: 'absolute' (the paper's ẑ(0) = z0) or 'relative'
      (ẑ1(0) = y(0) + z0_1, the LESO's first measurement plus an offset; ẑ_i(0) = z0_i for i ≥ 2),
      which generalises over initial states (MODEL.md §9); 'bumpless' is 'relative' with
      ẑ_{N+1}(0) moved so that the first θ1d* equals y(0) (`outer_loop.bumpless_z0`): the SMC
      starts with no position error, whatever the initial state and reference.
    sensor_delay_varies: the true sensor delay `Params.sensor_delay` differs between the rollouts
      of a vmapped batch (scenario families, delay mismatch): lays the sensor delay line out for a
      per-rollout read (`legjax.delay`, `read_first`), 4x faster for the forward-mode tuning
      gradient and slower where the delay is shared. The values are the same either way.
    delay_adjoint: how reverse mode differentiates the LADRC schemes' delay lines: 'transpose'
      (JAX's own; every mode) or 'history' (`legjax.delay`: no copy of the buffers per backward
      step; reverse mode only, forward mode then fails). The values are the same either way.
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
    mpc_offset_free: bool = False
    sensor_errors: bool = False
    load_step: bool = False
    force_law: str = "proportional"
    force_reference: str = "direct"
    force_samples: str = "all"
    command_scaling: bool = False
    force_decoupling: bool = False
    outer_feedback: str = "on"
    z0_mode: str = "absolute"
    smith_filter: bool = False
    sensor_delay_varies: bool = False
    delay_adjoint: str = "transpose"

    def __post_init__(self):
        choices = {"scheme": SCHEMES, "disturbance": DISTURBANCES, "predictor": PREDICTORS, "leso": DISCRETIZATIONS,
                   "smc_reference": SMC_REFERENCES, "force_sensor": FORCE_SENSORS, "outer_feedback": OUTER_FEEDBACK, "z0_mode": Z0_MODES,
                   "force_law": FORCE_LAWS, "force_reference": FORCE_REFERENCES, "force_samples": FORCE_SAMPLES,
                   "delay_adjoint": DELAY_ADJOINTS}  # fmt: skip
        for name, allowed in choices.items():
            one_of(name, getattr(self, name), allowed)
        for name in ("sensor_errors", "load_step", "smith_filter", "sensor_delay_varies", "command_scaling",
                     "force_decoupling"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"{name}={getattr(self, name)!r} must be True or False")
        if self.force_law != "proportional" and self.scheme in ("mpc", "rhmpc"):
            raise InputError(f"force_law={self.force_law!r} applies only to the schemes with an SMC, not {self.scheme!r}")
        if self.force_reference != "direct" and self.scheme in ("mpc", "rhmpc"):
            raise InputError(f"force_reference={self.force_reference!r} applies only to the schemes with an SMC, not {self.scheme!r}")
        if self.force_decoupling and self.scheme in ("mpc", "rhmpc"):
            raise InputError(f"force_decoupling=True applies only to the schemes with an SMC, not {self.scheme!r}")
        if self.force_samples != "all" and self.force_law != "integral":
            raise InputError(f"force_samples={self.force_samples!r} needs force_law='integral' (its regular-set weight), "
                             f"not {self.force_law!r}")  # fmt: skip
        if self.outer_feedback == "cut" and self.scheme != "sp":
            raise InputError(f"outer_feedback='cut' applies only to scheme 'sp' (the LESO then sees the predictor's ŷ alone), not {self.scheme!r}")
        if self.smith_filter and self.scheme != "sp":
            raise InputError(f"smith_filter=True applies only to scheme 'sp' (the Smith predictor), not {self.scheme!r}")
        if self.z0_mode != "absolute" and self.scheme not in LADRC_SCHEMES:
            raise InputError(f"z0_mode={self.z0_mode!r} applies only to the LADRC schemes {LADRC_SCHEMES} (the LESO's initial state)")
        dt, T = positive_float("dt", self.dt), positive_float("T", self.T)
        if dt > T:
            raise InputError(f"dt={dt!r} must not exceed T={T!r}")
        steps = T / dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise InputError(f"T={T!r} is not a whole number of steps of dt={dt!r} (T/dt = {steps!r})")
        delayed = self.scheme in DELAY_SCHEMES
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
                raise InputError(f"{name}={getattr(self, name)!r} must be True or False")
        order = self.order
        if self.scheme not in LADRC_SCHEMES:
            if order is not None:
                raise InputError(f"order={order!r} applies only to the LADRC schemes {LADRC_SCHEMES} (the LESO order N); "
                                 f"scheme {self.scheme!r} has no LESO: leave order None")  # fmt: skip
        elif isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 8:
            raise InputError(f"order={order!r} must be an integer LADRC order N in 1..8")
        for name in ("max_delay", "max_control_delay"):
            nonnegative_float(name, getattr(self, name))
        if self.scheme not in LADRC_SCHEMES and (self.max_delay > 0 or self.max_control_delay > 0 or self.sensor):
            raise InputError(
                f"scheme={self.scheme!r} feeds back the undelayed joint state: it has no sensor or delay "
                f"path (max_delay, max_control_delay and sensor apply to {LADRC_SCHEMES})"
            )
        if self.scheme != "sp" and self.predictor != "oracle":
            raise InputError(f"predictor={self.predictor!r} applies only to scheme 'sp'")
        s_min = nonnegative_float("s_min", self.s_min)
        if s_min >= 1.0:
            raise InputError(f"s_min={s_min!r} must be in [0, 1)")
        if positive_float("min_hold", self.min_hold) < dt:
            raise InputError(f"min_hold={self.min_hold!r} must be at least dt={dt!r}")
        self._check_mpc()

    def _check_mpc(self):
        if self.scheme != "rhmpc":
            for field in ("mpc_horizon", "mpc_moves", "mpc_interval", "qp_iterations", "qp_solver", "mpc_offset_free"):
                if getattr(self, field) != Config.__dataclass_fields__[field].default:
                    raise InputError(f"{field}={getattr(self, field)!r} applies only to scheme 'rhmpc'")
            return
        for name in ("mpc_horizon", "mpc_moves", "qp_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise InputError(f"{name}={value!r} must be a positive integer")
        if self.mpc_moves > self.mpc_horizon:
            raise InputError(f"mpc_moves={self.mpc_moves!r} must not exceed mpc_horizon={self.mpc_horizon!r} (N_u ≤ H)")
        one_of("qp_solver", self.qp_solver, QP_SOLVERS)
        if not isinstance(self.mpc_offset_free, (bool, np.bool_)):
            raise InputError(f"mpc_offset_free={self.mpc_offset_free!r} must be True or False")
        if self.qp_solver == "qpax":
            try:
                import qpax  # noqa: F401
            except ImportError:
                raise InputError("qp_solver='qpax' needs the qpax package: pip install qpax") from None
        ratio = positive_float("mpc_interval", self.mpc_interval) / self.dt
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise InputError(f"mpc_interval={self.mpc_interval!r} must be a whole number (≥ 1) of steps dt={self.dt!r}")
        if not self.saturation:
            raise InputError("saturation=False does not apply to scheme 'rhmpc': its QP keeps every torque within ±torque_limit")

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


def default_params(config: Config) -> Params:
    """Table 2 gains and the MODEL.md defaults for `config`'s scheme (every leaf strongly typed)."""
    return strongly_typed(_default_params(config))


def _default_params(config: Config) -> Params:
    delay = jnp.asarray(2.0 if config.scheme in DELAY_SCHEMES else 0.0)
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


def __getattr__(name: str):
    """Names that lived here before the gains and the validation had modules of their own (issue 28)."""
    if name == "validate":
        from legjax.validation import validate

        return validate
    if name in ("gain_names", "gains_from_dict", "gains_to_dict"):
        from legjax import gains

        return getattr(gains, name)
    raise AttributeError(f"module 'legjax.config' has no attribute {name!r}")
