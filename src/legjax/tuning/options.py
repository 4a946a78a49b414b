"""What a tuning run is: `TuneOptions` (the scheme, the tuned leaves and their bounds, the training
setup, the curriculum, the optimizer's settings), each checked before anything compiles, and
`RECOMMENDED`, what `python -m legjax.tune` uses per scheme unless told otherwise.
"""

import dataclasses
import math

from legjax.checks import InputError
from legjax.config import Config, Params
from legjax.gains import LADRC_SCHEMES
from legjax.run import configure
from legjax.tuning.objective import GRADIENT_MODES, Aggregate
from legjax.tuning.space import TuningSpace, make_space


@dataclasses.dataclass(frozen=True)
class TuneOptions:
    """Everything that determines a tuning run (stored in run.json; a resume must match it)."""

    scheme: str
    tune: tuple[str, ...] | None = None
    bounds: tuple[tuple[str, float, float], ...] = ()
    disturbance: str = "uniform"
    delay: float | None = None
    saturation: bool | float | None = None
    predictor: str = "oracle"
    T: float = 30.0
    dt: float = 1e-3
    seed: int = 0
    batch: int = 4
    test: int = 16
    steps: int = 80
    short_T: float = 10.0
    short_steps: int = 40
    lr: float = 0.05
    clip: float = 1.0
    patience: int = 15
    mode: str = "forward"
    weights: tuple[float, ...] = (1.0, 1.0, 1.0)  # w_θ, w_f, w_τ[, w_s[, w_p]] (objective.Weights)
    mismatch: float = 0.0  # each training rollout's true plant p scaled by U(1 − m, 1 + m)
    checkpoint_every: int = 10
    order: int | None = None  # LESO order N of the LADRC schemes (None: Table 2's)
    aggregate: str = "mean"  # or "cvar:α"
    starts: int = 1  # population size of the multi-start search (1: start from Table 2 alone)
    keep: int = 4  # population members refined by gradient
    spread: float = 1.0  # decades around Table 2 for the log-space gains
    population_steps: int = 20  # Adam steps for the refined members
    delay_mismatch: float = 0.0  # each training rollout's true sensor delay D·U(1 − δ, 1 + δ); the predictor keeps D
    force_sensor: str = "ideal"  # Config.force_sensor of training and held-out rollouts
    force_bandwidth: float | None = None  # ω_f of the lowpass force sensor (None: 200 rad/s)
    conditions: bool = True  # evaluate the result under the held-out conditions (tuning.report.conditions)
    search_seed: int | None = None  # seed of the multi-start draw (None: seed); the training rollouts keep seed's
    scenario: str = "paper"  # the scenario family of training and held-out rollouts (legjax.scenarios)
    knobs: tuple = ()  # (name, value) overrides of the family's knobs
    z0_mode: str = "absolute"  # Config.z0_mode (LADRC schemes): 'relative'/'bumpless' start the LESO at its first measurement
    force_law: str = "proportional"  # Config.force_law: 'integral' adds the tunable K_i
    force_reference: str = "direct"  # Config.force_reference: 'matched' compares f_m with f_d through the sensor's model
    force_samples: str = "all"  # Config.force_samples: 'regular' replaces the force samples taken near the singularity
    command_scaling: bool = False  # Config.command_scaling: the torque command scaled to the limit, its direction kept
    force_decoupling: bool = False  # Config.force_decoupling: the SMC's force command gives up the force of its motion terms
    smith_filter: bool = False  # Config.smith_filter (sp): the filtered Smith predictor, its tunable Tf
    reference_feedforward: bool = False  # tune the LADRC's reference feedforward k_rf (controllers.ladrc.ladrc_control)
    # A cascade (LADRC schemes): tune its SMC inner loop alone first (inner_options), then start from
    # it. The command line does the first stage (`tune._inner_stage`) and sets `start`; a Tuner made
    # directly starts where `start` says.
    inner_first: bool = False
    baseline_smc: str | None = None  # a tuned smc gains file set beside the result in the scenario evaluation
    adversary: bool = True  # search the worst scenario by gradient after tuning (scenario families only)
    start: str | None = None  # a gains file the search starts from (this scheme's, or smc's for the inner loop of a cascade)
    # The robustness term of the loss (objective.Robust, issue 26): a bound on the nominal loop's
    # peak sensitivity M_s, and/or an interval of true sensor delays over which M_s keeps a bound
    # (max_ms, else ROBUST_MS); robust_weight scales it.
    max_ms: float | None = None
    delay_interval: tuple[float, float] | None = None
    robust_weight: float = 10.0

    @property
    def family(self):
        from legjax.scenarios import family

        return family(self.scenario, **{name: value for name, value in self.knobs})

    @property
    def scenario_varies(self) -> bool:
        """Whether the family draws anything (the `paper` family, fixed, keeps the seed-keyed batches)."""
        fam = self.family
        from legjax.scenarios import Knobs

        return not all(fam.fixed(name) for name in Knobs._fields)

    @property
    def population_seed(self) -> int:
        return self.seed if self.search_seed is None else self.search_seed

    def check(self) -> None:
        """ValueError for an option out of range, before anything is compiled."""

        def positive_int(name, value, upper=None):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1 or (upper and value > upper):
                raise InputError(f"{name}={value!r} must be an integer in 1..{upper or '∞'}")

        from legjax.plant import default_plant
        from legjax.studies.draws import check_mismatch

        check_mismatch(self.mismatch, default_plant().p)  # larger factors can make a leg's M_L vanish
        fam = self.family  # ValueError for an unknown family or knob
        if self.scenario_varies and (self.mismatch or self.delay_mismatch):
            raise InputError(f"--mismatch and --delay-mismatch apply to the paper scenario; the {self.scenario!r} family draws the "
                             "true plant and delay itself (override them with --knob plant_factors=LO:HI, --knob delay_factor=LO:HI)")  # fmt: skip
        check_mismatch(max(0.0, 1.0 - fam.plant_factors[0], fam.plant_factors[1] - 1.0), default_plant().p)
        if len(self.weights) not in (3, 4, 5):
            raise InputError(f"weights={list(self.weights)!r} must be three to five numbers (θ1, f, torque[, settled θ1[, peak torque]])")
        d = self.delay_mismatch
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d < 1.0:
            raise InputError(f"delay_mismatch={d!r} must be in [0, 1)")
        if d and self.nominal_delay == 0.0:
            hint = "give --delay" if self.scheme in LADRC_SCHEMES else "only ladrc, ladrc4 and sp have a sensor delay"
            raise InputError(f"delay_mismatch={d!r} needs a sensor delay; scheme {self.scheme!r} runs with none ({hint})")
        positive_int("batch", self.batch, 500)
        positive_int("test", self.test, 500)
        positive_int("steps", self.steps)
        positive_int("patience", self.patience)
        positive_int("checkpoint_every", self.checkpoint_every)
        if isinstance(self.short_steps, bool) or not isinstance(self.short_steps, int) or not 0 <= self.short_steps < self.steps:
            raise InputError(f"short_steps={self.short_steps!r} must be an integer in 0..steps−1 = {self.steps - 1}")
        for name in ("lr", "clip", "short_T"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"{name}={value!r} must be a positive number")
        if self.short_T > self.T:
            raise InputError(f"short_T={self.short_T!r} must not exceed T={self.T!r}")
        if any(not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0) for w in self.weights) or not any(self.weights):
            raise InputError(f"weights={list(self.weights)!r} must be numbers ≥ 0, not all zero")
        if self.mode not in GRADIENT_MODES:
            raise InputError(f"mode={self.mode!r} is not one of {list(GRADIENT_MODES)}")
        if self.scheme == "rhmpc" and self.mode == "forward":
            raise InputError("mode='forward' cannot differentiate rhmpc's QPs (jaxopt's implicit differentiation is a custom VJP, "
                             "reverse mode only): use --mode reverse, rhmpc's default")  # fmt: skip
        for name in ("seed", "search_seed"):
            value = getattr(self, name)
            if (value is not None or name == "seed") and (isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**20):
                raise InputError(f"{name}={value!r} must be an integer in [0, 2**20)")
        if self.order is not None:
            if self.scheme not in LADRC_SCHEMES:
                raise InputError(f"order={self.order!r} applies only to the LADRC schemes {list(LADRC_SCHEMES)}")
            positive_int("order", self.order, 8)
        if self.inner_first and self.scheme not in LADRC_SCHEMES:
            raise InputError(f"inner_first tunes a cascade's inner loop; scheme {self.scheme!r} is not one of {list(LADRC_SCHEMES)}")
        if self.reference_feedforward and self.scheme not in LADRC_SCHEMES:
            raise InputError(f"reference_feedforward applies only to the LADRC schemes {list(LADRC_SCHEMES)}, not {self.scheme!r}")
        Aggregate.parse(self.aggregate)
        positive_int("starts", self.starts, 4096)
        positive_int("keep", self.keep, 4096)  # at most `starts` are refined
        if isinstance(self.population_steps, bool) or not isinstance(self.population_steps, int) or self.population_steps < 0:
            raise InputError(f"population_steps={self.population_steps!r} must be an integer ≥ 0")
        if not (isinstance(self.spread, (int, float)) and math.isfinite(self.spread) and 0 < self.spread <= 3):
            raise InputError(f"spread={self.spread!r} must be a number of decades in (0, 3]")
        self._check_robust()

    def _check_robust(self) -> None:
        def number(value) -> bool:
            return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

        if self.max_ms is None and self.delay_interval is None:
            if self.robust_weight != 10.0:
                raise InputError(f"robust_weight={self.robust_weight!r} weighs the robustness term, which needs --max-ms or --delay-interval")
            return
        if self.scheme not in LADRC_SCHEMES:
            raise InputError(f"--max-ms and --delay-interval bound the outer loop's margins; scheme {self.scheme!r} has no outer loop "
                             f"(one of {list(LADRC_SCHEMES)})")  # fmt: skip
        if self.max_ms is not None and not (number(self.max_ms) and self.max_ms > 1.0):
            raise InputError(f"max_ms={self.max_ms!r} must be a number > 1 (M_s = max |1/(1 + L)| is at least 1 where L vanishes)")
        interval = self.delay_interval
        if interval is not None and not (len(interval) == 2 and all(number(v) for v in interval) and 0.0 <= interval[0] < interval[1]):
            raise InputError(f"delay_interval={interval!r} must be two true delays 0 ≤ LO < HI (s)")
        if not (number(self.robust_weight) and self.robust_weight > 0):
            raise InputError(f"robust_weight={self.robust_weight!r} must be a positive number")

    def robust(self):
        """The loss's robustness term (objective.Robust), or None: M_s ≤ max_ms at the nominal delay,
        or at ROBUST_DELAYS true delays evenly over delay_interval (with max_ms, else ROBUST_MS)."""
        from legjax.tuning.objective import Robust

        if self.max_ms is None and self.delay_interval is None:
            return None
        bound = ROBUST_MS if self.max_ms is None else float(self.max_ms)
        if self.delay_interval is None:
            delays = (float(self.nominal_delay),)
        else:
            lo, hi = self.delay_interval
            delays = tuple(float(lo + (hi - lo) * i / (ROBUST_DELAYS - 1)) for i in range(ROBUST_DELAYS))
        return Robust(bound, delays, float(self.robust_weight))

    @classmethod
    def from_json(cls, data: dict) -> "TuneOptions":
        """The options as run.json and gains.json store them (lists for tuples)."""
        values = dict(data)
        values["tune"] = tuple(values["tune"]) if values.get("tune") is not None else None
        values["bounds"] = tuple(tuple(b) for b in values.get("bounds", ()))
        values["weights"] = tuple(values["weights"])
        values["knobs"] = tuple((name, tuple(v) if isinstance(v, list) else v) for name, v in values.get("knobs", ()))
        if values.get("delay_interval") is not None:
            values["delay_interval"] = tuple(values["delay_interval"])
        return cls(**values)

    @classmethod
    def recommended(cls, scheme: str, **overrides) -> "TuneOptions":
        """The command line's defaults: these options with the scheme's RECOMMENDED values, then
        `overrides` (None values count as not given)."""
        given = {k: v for k, v in overrides.items() if v is not None}
        values = {**RECOMMENDED.get(scheme, {}), **given}
        if values.get("force_law", "proportional") != "integral" and "force_samples" not in given:
            values.pop("force_samples", None)  # the recommended 'regular' is the integral law's (Config.force_samples)
        return cls(scheme, **values)

    @property
    def effective_saturation(self) -> bool | float:
        """--saturation, or the scheme's default torque limit (on for ladrc4 and sp): what a
        baseline set beside this run gets, an equal budget."""
        from legjax.config import Config

        return Config(self.scheme).saturation if self.saturation is None else self.saturation

    @property
    def inner_stage(self) -> bool:
        """Whether the command line runs the cascade's first stage: `inner_first`, no `start` of
        the user's own, and (with --tune) some of the SMC's gains to tune."""
        return self.inner_first and self.start is None and (self.tune is None or any(n in SMC_LABELS for n in self.tune))

    def inner_options(self) -> "TuneOptions":
        """The options of a cascade's first stage (`inner_first`): smc alone, tuned on this run's
        scenarios, training batch, loss, force sensing and force law, with this run's torque limit
        (an equal budget), its steps and population this run's, the SMC's part of --tune and
        --bound; no held-out study of its own. Forward mode, whatever this run's: the SMC alone has
        no delay line, and its few gains make forward mode the cheaper."""
        tune = None if self.tune is None else tuple(n for n in self.tune if n in SMC_LABELS)
        return dataclasses.replace(
            self, scheme="smc", tune=tune, bounds=tuple(b for b in self.bounds if b[0] in SMC_LABELS),
            order=None, predictor="oracle", delay=None, delay_mismatch=0.0, saturation=self.effective_saturation, z0_mode="absolute",
            smith_filter=False, reference_feedforward=False, inner_first=False, start=None, baseline_smc=None, mode="forward",
            adversary=False, conditions=False, max_ms=None, delay_interval=None,
        )  # fmt: skip

    @property
    def train_seeds(self) -> list[int]:
        """Integer disturbance seeds, as `python -m legjax.simulate --seed` takes them."""
        return [1000 * self.seed + i for i in range(self.batch)]

    @property
    def test_seeds(self) -> list[int]:
        """Held out: never used in training (disjoint from every run's training range 0..499)."""
        return [1000 * self.seed + 500 + i for i in range(self.test)]

    @property
    def nominal_delay(self) -> float:
        """The sensor delay D^s the predictor assumes (s): --delay, or the scheme's default."""
        from legjax.run import nominal_delay

        return nominal_delay(self.scheme, self.delay)

    def setup(self, T: float) -> tuple[Config, Params]:
        from legjax.noise import realistic_noise
        from legjax.scenarios import config_options

        extra = {} if self.order is None else {"order": self.order}
        if self.delay_mismatch:  # the delay lines must hold the longest true delay
            extra["max_delay"] = self.nominal_delay * (1.0 + self.delay_mismatch)
            extra["sensor_delay_varies"] = True  # each training rollout has its own true delay
        if self.scheme in LADRC_SCHEMES:
            extra["z0_mode"] = self.z0_mode
        if self.force_law != "proportional":
            extra["force_law"] = self.force_law
        if self.force_reference != "direct":
            extra["force_reference"] = self.force_reference
        if self.force_samples != "all":
            extra["force_samples"] = self.force_samples
        if self.command_scaling:
            extra["command_scaling"] = True
        if self.force_decoupling:
            extra["force_decoupling"] = True
        if self.smith_filter:
            extra["smith_filter"] = True
        fam = self.family
        extra.update({k: v for k, v in config_options(fam, self.nominal_delay).items() if k != "force_sensor"})
        config, params = configure(
            self.scheme, disturbance=self.disturbance, T=T, dt=self.dt, delay=self.delay,
            saturation=self.saturation, predictor=self.predictor, force_sensor=self.force_sensor,
            force_bandwidth=self.force_bandwidth, **extra,
        )  # fmt: skip
        if fam.noise:
            params = params._replace(noise=realistic_noise())
        return config, params

    def space(self) -> TuningSpace:
        names = list(self.tune) if self.tune is not None else None
        return make_space(self.scheme, names, {n: (lo, hi) for n, lo, hi in self.bounds}, order=self.order,
                          force_integral=self.force_law == "integral", smith_filter=self.smith_filter,
                          reference_feedforward=self.reference_feedforward)  # fmt: skip


ROBUST_MS = 2.0  # the M_s bound of --delay-interval without --max-ms (M_s ≤ 2: GM ≥ 6 dB, PM ≥ 29°)
ROBUST_DELAYS = 5  # true delays of --delay-interval's term, its ends included

SMC_LABELS = ("Kp", "Kp1", "Kp2", "Kf", "Delta", "Ki")  # what --tune and --bound may name of the SMC


# What `python -m legjax.tune` uses unless told otherwise, per scheme (docs/tuning.md, "Defaults").
# Every scheme searches from a population. For sp, the main job, the measurements of issue 11 chose
# the rest: the predictor's output weight k_pv takes the sensor's lag out of the loop, which leaves
# the second-order plant that Table 2's N = 2 LESO models; training with the model predictor on
# ±20 % mismatched plants (8 rollouts) and the 200 rad/s force sensor makes the gains hold there.
RECOMMENDED: dict[str, dict] = {
    "mpc": {"starts": 64}, "smc": {"starts": 64}, "ladrc": {"starts": 64}, "ladrc4": {"starts": 64},
    # sp since issue 24: trained on the realistic scenarios of MODEL.md §9, the LESO started at its
    # first measurement and bumpless (the SMC's first reference is that measurement), the integral
    # force law; judged on 256 held-out scenarios. The cascade is
    # designed inner loop first (the SMC tuned alone, then the whole from there) and the LADRC
    # tracks in its feedforward form (k_rf tuned). The whole-run ISE θ1, mostly the start-up from up
    # to 1.3 rad of initial error, weighs 0.25: at 1 the tuner bought a fast start with commanded
    # torques beyond the limit. The fifth weight, 30 on the commanded torque's peak beyond the limit
    # (P_peak), keeps the start-up's commands near the ±200 N·m the motors give (held-out p99 222
    # against 791 N·m without it), and the force feedback compares the sensed force with the
    # reference through the sensor's model (force_reference 'matched'), which with the peak term
    # tracks 2.2x better than 'direct' and takes 42 % off the paper scenario's ISE f. docs/tuning.md,
    # "The realistic world".
    "sp": {"starts": 64, "order": 2, "predictor": "model", "batch": 8, "force_sensor": "lowpass", "scenario": "realistic",
           "z0_mode": "bumpless", "force_law": "integral", "force_reference": "matched", "force_samples": "regular", "command_scaling": True, "force_decoupling": True, "smith_filter": True, "weights": (0.25, 1.0, 1.0, 1.0, 30.0), "test": 256,
           "steps": 50, "short_steps": 35, "patience": 8, "reference_feedforward": True, "inner_first": True,
           # Reverse mode with the delay lines' history adjoint (Objective): 2.6× the loss at T = 30 s
           # against forward mode's 7.5× over the 15 leaves (docs/performance.md).
           "mode": "reverse"},
    # rhmpc: a QP per 10 ms makes each rollout ~10x an smc one, and jaxopt's implicit
    # differentiation is a custom VJP, which forward mode cannot go through.
    "rhmpc": {"starts": 16, "mode": "reverse"},
}  # fmt: skip
