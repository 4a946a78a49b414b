"""The tuning loop: optax Adam on the log-gains, with the safeguards the measurements called for.

- A curriculum: the first `short_steps` steps use a short horizon (cheap, and the gradient through
  a long delayed rollout is noisier), the rest the full one. Each stage starts a fresh Adam whose
  cosine schedule decays over that stage.
- `optax.clip_by_global_norm` against exploding gradients, `optax.apply_if_finite` to skip
  non-finite ones.
- A multi-start population around Table 2 (`legjax.tuning.population`, `starts` > 1) picks the
  point the descent starts from.
- Step rejection: if a step makes a training rollout diverge that the last accepted point kept
  (or makes the loss non-finite), the gains go back to the last accepted ones and later steps are
  halved. Diverged rollouts are left out of the loss (their frozen state gives a finite loss with
  a meaningless gradient), so rejection is what keeps divergence from being free.
- Early stopping on the full horizon when the loss has not improved by 0.1 % for `patience` steps;
  the result is the best full-horizon point seen (fewest diverged rollouts, then lowest loss).
Deterministic for given options: the training keys come from the seed, nothing else is random.
"""

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from legjax.config import LADRC_SCHEMES, Config, Params
from legjax.run import configure
from legjax.tuning.objective import (
    GRADIENT_MODES,
    Aggregate,
    Normalisers,
    PlantBatch,
    Weights,
    aggregate_losses,
    batch_metrics,
    batch_metrics_jit,
    loss_from_metrics,
    make_objective,
    normalisers_of,
)
from legjax.tuning.population import population_search, sample_starts, shared_rows, typical_normalisers
from legjax.tuning.space import TuningSpace, check_start_inside, make_space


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
    weights: tuple[float, ...] = (1.0, 1.0, 1.0)  # w_θ, w_f, w_τ[, w_s] (objective.Weights)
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
    smith_filter: bool = False  # Config.smith_filter (sp): the filtered Smith predictor, its tunable Tf
    reference_feedforward: bool = False  # tune the LADRC's reference feedforward k_rf (controllers.ladrc.ladrc_control)
    # A cascade (LADRC schemes): tune its SMC inner loop alone first (inner_options), then start from
    # it. The command line does the first stage (tune._inner_stage) and sets `start`; a Tuner made
    # directly starts where `start` says.
    inner_first: bool = False
    baseline_smc: str | None = None  # a tuned smc gains file set beside the result in the scenario evaluation
    adversary: bool = True  # search the worst scenario by gradient after tuning (scenario families only)
    start: str | None = None  # a gains file the search starts from (this scheme's, or smc's for the inner loop of a cascade)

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
                raise ValueError(f"{name}={value!r} must be an integer in 1..{upper or '∞'}")

        from legjax.plant import default_plant
        from legjax.studies.montecarlo import check_mismatch

        check_mismatch(self.mismatch, default_plant().p)  # larger factors can make a leg's M_L vanish
        fam = self.family  # ValueError for an unknown family or knob
        if self.scenario_varies and (self.mismatch or self.delay_mismatch):
            raise ValueError(f"--mismatch and --delay-mismatch apply to the paper scenario; the {self.scenario!r} family draws the "
                             "true plant and delay itself (override them with --knob plant_factors=LO:HI, --knob delay_factor=LO:HI)")  # fmt: skip
        check_mismatch(max(0.0, 1.0 - fam.plant_factors[0], fam.plant_factors[1] - 1.0), default_plant().p)
        if len(self.weights) not in (3, 4):
            raise ValueError(f"weights={list(self.weights)!r} must be three or four numbers (θ1, f, torque[, settled θ1])")
        d = self.delay_mismatch
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d < 1.0:
            raise ValueError(f"delay_mismatch={d!r} must be in [0, 1)")
        if d and self.nominal_delay == 0.0:
            hint = "give --delay" if self.scheme in LADRC_SCHEMES else "only ladrc, ladrc4 and sp have a sensor delay"
            raise ValueError(f"delay_mismatch={d!r} needs a sensor delay; scheme {self.scheme!r} runs with none ({hint})")
        positive_int("batch", self.batch, 500)
        positive_int("test", self.test, 500)
        positive_int("steps", self.steps)
        positive_int("patience", self.patience)
        positive_int("checkpoint_every", self.checkpoint_every)
        if isinstance(self.short_steps, bool) or not isinstance(self.short_steps, int) or not 0 <= self.short_steps < self.steps:
            raise ValueError(f"short_steps={self.short_steps!r} must be an integer in 0..steps−1 = {self.steps - 1}")
        for name in ("lr", "clip", "short_T"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} must be a positive number")
        if self.short_T > self.T:
            raise ValueError(f"short_T={self.short_T!r} must not exceed T={self.T!r}")
        if any(not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0) for w in self.weights) or not any(self.weights):
            raise ValueError(f"weights={list(self.weights)!r} must be numbers ≥ 0, not all zero")
        if self.mode not in GRADIENT_MODES:
            raise ValueError(f"mode={self.mode!r} is not one of {list(GRADIENT_MODES)}")
        if self.scheme == "rhmpc" and self.mode == "forward":
            raise ValueError("mode='forward' cannot differentiate rhmpc's QPs (jaxopt's implicit differentiation is a custom VJP, "
                             "reverse mode only): use --mode reverse, rhmpc's default")  # fmt: skip
        for name in ("seed", "search_seed"):
            value = getattr(self, name)
            if (value is not None or name == "seed") and (isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**20):
                raise ValueError(f"{name}={value!r} must be an integer in [0, 2**20)")
        if self.order is not None:
            if self.scheme not in LADRC_SCHEMES:
                raise ValueError(f"order={self.order!r} applies only to the LADRC schemes {list(LADRC_SCHEMES)}")
            positive_int("order", self.order, 8)
        if self.inner_first and self.scheme not in LADRC_SCHEMES:
            raise ValueError(f"inner_first tunes a cascade's inner loop; scheme {self.scheme!r} is not one of {list(LADRC_SCHEMES)}")
        if self.reference_feedforward and self.scheme not in LADRC_SCHEMES:
            raise ValueError(f"reference_feedforward applies only to the LADRC schemes {list(LADRC_SCHEMES)}, not {self.scheme!r}")
        Aggregate.parse(self.aggregate)
        positive_int("starts", self.starts, 4096)
        positive_int("keep", self.keep, 4096)  # at most `starts` are refined
        if isinstance(self.population_steps, bool) or not isinstance(self.population_steps, int) or self.population_steps < 0:
            raise ValueError(f"population_steps={self.population_steps!r} must be an integer ≥ 0")
        if not (isinstance(self.spread, (int, float)) and math.isfinite(self.spread) and 0 < self.spread <= 3):
            raise ValueError(f"spread={self.spread!r} must be a number of decades in (0, 3]")

    @classmethod
    def from_json(cls, data: dict) -> "TuneOptions":
        """The options as run.json and gains.json store them (lists for tuples)."""
        values = dict(data)
        values["tune"] = tuple(values["tune"]) if values.get("tune") is not None else None
        values["bounds"] = tuple(tuple(b) for b in values.get("bounds", ()))
        values["weights"] = tuple(values["weights"])
        values["knobs"] = tuple((name, tuple(v) if isinstance(v, list) else v) for name, v in values.get("knobs", ()))
        return cls(**values)

    @classmethod
    def recommended(cls, scheme: str, **overrides) -> "TuneOptions":
        """The command line's defaults: these options with the scheme's RECOMMENDED values, then
        `overrides` (None values count as not given)."""
        values = {**RECOMMENDED.get(scheme, {}), **{k: v for k, v in overrides.items() if v is not None}}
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
        --bound; no held-out study of its own."""
        tune = None if self.tune is None else tuple(n for n in self.tune if n in SMC_LABELS)
        return dataclasses.replace(
            self, scheme="smc", tune=tune, bounds=tuple(b for b in self.bounds if b[0] in SMC_LABELS),
            order=None, predictor="oracle", delay=None, delay_mismatch=0.0, saturation=self.effective_saturation, z0_mode="absolute",
            smith_filter=False, reference_feedforward=False, inner_first=False, start=None, baseline_smc=None,
            adversary=False, conditions=False,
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
    # torques beyond the limit. docs/tuning.md, "The realistic world".
    "sp": {"starts": 64, "order": 2, "predictor": "model", "batch": 8, "force_sensor": "lowpass", "scenario": "realistic",
           "z0_mode": "bumpless", "force_law": "integral", "smith_filter": True, "weights": (0.25, 1.0, 1.0, 1.0), "test": 256,
           "steps": 50, "short_steps": 35, "patience": 8, "reference_feedforward": True, "inner_first": True},
    # rhmpc: a QP per 10 ms makes each rollout ~10x an smc one, and jaxopt's implicit
    # differentiation is a custom VJP, which forward mode cannot go through.
    "rhmpc": {"starts": 16, "mode": "reverse"},
}  # fmt: skip


def keys_of(seeds: list[int]) -> jax.Array:
    return jnp.stack([jax.random.PRNGKey(s) for s in seeds])


# The scenario streams of a tuning run: training and held-out keys are fold_in(fold_in(PRNGKey(seed),
# tag), i), two tags, so the held-out scenarios come from a stream the tuner never touches.
TRAIN_STREAM = 0x7A11
HELDOUT_STREAM = 0x4E1D


def scenario_keys(seed: int, n: int, stream: int) -> jax.Array:
    base = jax.random.fold_in(jax.random.PRNGKey(seed), stream)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n))


def scenario_batch(options: TuneOptions, n: int, stream: int):
    from legjax.scenarios import draw_batch
    from legjax.tuning.objective import ScenarioBatch

    keys = scenario_keys(options.seed, n, stream)
    return ScenarioBatch(keys, draw_batch(options.family, keys))


def heldout_batch(options: TuneOptions):
    """The held-out rollouts: the test seeds' keys, or (a varying scenario family) `test` scenarios
    from the held-out stream."""
    if options.scenario_varies:
        return scenario_batch(options, options.test, HELDOUT_STREAM)
    return keys_of(options.test_seeds)


def train_batch(options: TuneOptions, params: Params):
    """The training rollouts: PRNG keys of the training seeds, and with --mismatch a true plant per
    rollout (legjax.studies' draw: a study and the tuner perturb a key's plant alike); for a varying
    scenario family, `batch` scenarios from the training stream."""
    if options.scenario_varies:
        return scenario_batch(options, options.batch, TRAIN_STREAM)
    keys = keys_of(options.train_seeds)
    if options.mismatch == 0.0 and options.delay_mismatch == 0.0:
        return keys
    from legjax.studies.montecarlo import perturbed_delays, perturbed_plants

    p = perturbed_plants(keys, params.plant.p, options.mismatch)
    delays = perturbed_delays(keys, options.nominal_delay, options.delay_mismatch) if options.delay_mismatch else None
    return PlantBatch(keys, p, delays)


def make_schedule(options: TuneOptions, decay_steps: int) -> optax.Schedule:
    """Cosine decay from --lr to a tenth of it over one stage."""
    return optax.cosine_decay_schedule(options.lr, decay_steps=max(decay_steps, 1), alpha=0.1)


def make_optimizer(options: TuneOptions, decay_steps: int) -> optax.GradientTransformation:
    """Adam on the scheduled rate after global-norm clipping; non-finite gradients change nothing."""
    inner = optax.chain(optax.clip_by_global_norm(options.clip), optax.adam(make_schedule(options, decay_steps)))
    return optax.apply_if_finite(inner, max_consecutive_errors=10)


def applied_updates(opt_state) -> int:
    """Updates the stage's Adam has applied (rejected and non-finite steps do not count)."""
    return int(opt_state.inner_state[1][1].count)  # ApplyIfFinite → chain → ScaleBySchedule


KI_START = 100.0  # 1/s: the start of a tuned K_i (docs/tuning.md)
TF_START = 2.0  # s: the start of a tuned Smith filter, the predictor's delay D


@dataclasses.dataclass
class TrainState:
    step: int
    phi: np.ndarray  # current log-gains
    accepted_phi: np.ndarray  # last point whose step was accepted
    accepted_diverged: int
    scale: float  # multiplier on updates, halved at each rejection
    best_phi: np.ndarray
    best_loss: float
    best_step: int
    since_best: int
    stopped_early: bool
    history: list[dict]
    population: dict | None = None  # the multi-start search's record (legjax.tuning.population)
    normaliser_phi: list | None = None  # the point whose ISEs normalise the loss, when Table 2 diverges
    accepted_mask: list | None = None  # which training rollouts diverged at the last accepted point
    best_diverged: int = 1 << 30  # diverged rollouts at the best point

    def to_json(self) -> dict:
        out = dataclasses.asdict(self)
        for name in ("phi", "accepted_phi", "best_phi"):
            out[name] = np.asarray(out[name]).tolist()
        return out

    @classmethod
    def from_json(cls, data: dict) -> "TrainState":
        fields = {f.name for f in dataclasses.fields(cls)}
        values = {k: data[k] for k in fields if k in data}
        for name in ("phi", "accepted_phi", "best_phi"):
            values[name] = np.asarray(values[name], dtype=np.float64)
        return cls(**values)


class Tuner:
    """Runs TuneOptions step by step; the caller owns files, progress and interruption."""

    def __init__(self, options: TuneOptions):
        options.check()
        self.options = options
        self.space = options.space()
        self.config, self.params = options.setup(options.T)
        self.notes: list[str] = []  # what the tuner decided for the user (printed by the command)
        self._bound_sampled_force_loop()
        self._neutral_start()
        self._start_from_file()
        check_start_inside(self.space, self.params.gains)
        self._optimizers = {}
        self.train_keys = train_batch(options, self.params)
        self._objectives: dict[int, Callable] = {}
        self.norms: dict[int, Normalisers] = {}
        self.baseline_metrics: dict[int, dict] = {}  # Table 2 on each stage's training batch
        self.weights = Weights(*options.weights)
        self.normaliser_phi: np.ndarray | None = None  # set when Table 2 diverges and the population chose the start

    def _neutral_start(self) -> None:
        """Table 2 has K_i = 0 (no integral), outside K_i's log-space bounds, and an absolute ẑ(0)
        made for θ1(0) = 1.5 rad: where the run tunes K_i, it starts at KI_START; with a relative
        ẑ(0) the LESO starts at its first measurement with zero derivatives (ẑ(0) offsets 0)."""
        gains = self.params.gains
        labels = self.space.labels
        if "Ki" in labels and float(gains.Ki) == 0.0:
            ki = next(t for t in self.space.tunables if t.label == "Ki")
            start = min(max(KI_START, ki.lower), ki.upper)
            gains = gains._replace(Ki=jnp.asarray(start, dtype=gains.Kf.dtype))
            self.notes.append(f"K_i starts at {start:g} 1/s (Table 2 has no integral force term)")
        if "Tf" in labels and float(gains.Tf) == 0.0:
            gains = gains._replace(Tf=jnp.asarray(TF_START, dtype=gains.Kf.dtype))
            self.notes.append(f"the Smith predictor's filter starts at Tf = {TF_START:g} s (Table 2 has no filter)")
        if self.config.z0_mode != "absolute" and hasattr(gains, "z0") and bool(np.any(np.asarray(gains.z0) != 0)):
            gains = gains._replace(z0=jnp.zeros_like(gains.z0))
            self.notes.append(f"ẑ(0) is {self.config.z0_mode} (relative to the LESO's first measurement): its offsets start at 0")
        self.params = self.params._replace(gains=gains)

    def _start_from_file(self) -> None:
        """--start FILE: the search starts from a gains file's values instead of Table 2's: the
        scheme's own gains, or (for a LADRC scheme) an smc file's K_p, K_f, Δ, K_i, the inner loop
        tuned first, as a cascade is designed. Values outside the bounds move onto them."""
        if self.options.start is None:
            return
        from legjax.config import gains_from_dict
        from legjax.io import load_gains_file

        path = self.options.start
        import json

        try:
            scheme = json.loads(open(path).read()).get("scheme", self.options.scheme)
        except (OSError, ValueError, AttributeError):
            scheme = self.options.scheme
        gains = self.params.gains
        if scheme == self.options.scheme:
            values = gains_from_dict(scheme, load_gains_file(path, scheme), self.config.order)
            updates = values._asdict()
        elif scheme == "smc" and hasattr(gains, "smc"):
            inner = gains_from_dict("smc", load_gains_file(path, "smc"))
            updates = inner._asdict()
        else:
            raise ValueError(f"--start {path!r} holds {scheme!r} gains; scheme {self.options.scheme!r} starts from its own or (LADRC) smc's")
        if "Ki" in updates and float(updates["Ki"]) == 0.0 and "Ki" in self.space.labels:
            updates.pop("Ki")  # keep K_i's neutral start: 0 is off its log-space bounds
        gains = gains._replace(**{k: v for k, v in updates.items() if k in gains._fields})
        phi = self.space.encode(gains)
        inside = self.space.project(phi)
        if not bool(jnp.all(inside == phi)):  # onto the bounds (values inside them are kept exactly)
            gains = self.space.decode(inside, gains)
        self.params = self.params._replace(gains=gains)
        self.notes.append(f"the search starts from {path} ({scheme} gains) instead of Table 2")

    def _bound_sampled_force_loop(self) -> None:
        """With a sampled force sensor the force loop is the recurrence m⁺ = a·m + (1 − a)·f,
        f = c − K_f·m, stable only for K_f < (1 + a)/(1 − a) (docs/model.md, 'Force sensing'). K_f's
        upper bound becomes 90 % of that limit unless the user bounds K_f, and the start's K_f
        (Table 2's 140, unstable there) moves into the bounds, so that the search does not start
        from a loop unstable by construction. An untuned K_f above the limit is refused."""
        if self.config.force_sensor == "ideal" or not hasattr(self.params.gains, "Kf"):
            return
        a = math.exp(-float(self.params.force_bandwidth) * self.config.dt) if self.config.force_sensor == "lowpass" else 0.0
        limit = (1.0 + a) / (1.0 - a)
        gains = self.params.gains  # SMCGains and LADRCSMCGains both hold Kf
        start = float(gains.Kf)
        kf = next((t for t in self.space.tunables if t.label == "Kf"), None)
        if kf is None:
            if start >= limit:
                raise ValueError(f"K_f = {start:.4g} is not tuned (--tune) and the {self.config.force_sensor} force sensor's loop is "
                                 f"unstable for K_f ≥ {limit:.4g}; tune Kf as well")  # fmt: skip
            return
        user_bound = any(n == "Kf" for n, _, _ in self.options.bounds)
        upper = kf.upper if user_bound else min(kf.upper, 0.9 * limit)
        self.space = dataclasses.replace(self.space, tunables=tuple(dataclasses.replace(t, upper=upper) if t is kf else t for t in self.space.tunables))
        text = f"the {self.config.force_sensor} force sensor's loop is stable for K_f < {limit:.4g} ((1 + a)/(1 − a)); K_f is bounded by {upper:.4g}"
        moved = min(max(start, kf.lower), upper)
        if moved != start:
            text += f" and the start's K_f = {start:.4g} moves to {moved:.4g}"
            self.params = self.params._replace(gains=gains._replace(Kf=jnp.asarray(moved, dtype=gains.Kf.dtype)))
        if upper >= limit:
            text += " (the given bound reaches past the limit)"
        self.notes.append(text)

    def stage(self, step: int) -> int:
        return 0 if step < self.options.short_steps else 1

    def stage_steps(self, stage: int) -> tuple[int, int]:
        """(first step, number of steps) of a stage."""
        o = self.options
        return (0, o.short_steps) if stage == 0 else (o.short_steps, o.steps - o.short_steps)

    def optimizer(self, stage: int) -> optax.GradientTransformation:
        """Each stage starts a fresh Adam: the loss is normalised anew and the first stage's
        moments (from larger gradients) would otherwise shrink the second stage's steps."""
        if stage not in self._optimizers:
            self._optimizers[stage] = make_optimizer(self.options, self.stage_steps(stage)[1])
        return self._optimizers[stage]

    def horizon(self, stage: int) -> float:
        return self.options.short_T if stage == 0 else self.options.T

    def objective(self, stage: int):
        if stage not in self._objectives:
            config, params = self._setup(stage)
            # The normalisers are the start's ISEs: Table 2 (after any bound the tuner set), or the
            # population's chosen point when Table 2 diverges on the training batch.
            self.baseline(stage)
            reference = params
            if self.normaliser_phi is not None and self._start_diverges(stage):
                reference = params._replace(gains=self.space.decode(jnp.asarray(self.normaliser_phi), params.gains))
            metrics = self.baseline_metrics[stage] if reference is params else batch_metrics_jit(config, reference, self.train_keys)
            self.norms[stage] = normalisers_of(metrics)
            self._objectives[stage] = make_objective(config, params, self.space, self.train_keys, self.weights, self.norms[stage],
                                                     self.options.mode, Aggregate.parse(self.options.aggregate))  # fmt: skip
        return self._objectives[stage]

    def _setup(self, stage: int) -> tuple[Config, Params]:
        config, params = self.options.setup(self.horizon(stage))
        return config, params._replace(gains=self.params.gains)  # the start, after any bound the tuner set

    def baseline(self, stage: int) -> dict:
        """The start's metrics on the stage's training batch (computed once)."""
        if stage not in self.baseline_metrics:
            config, params = self._setup(stage)
            self.baseline_metrics[stage] = batch_metrics_jit(config, params, self.train_keys)
        return self.baseline_metrics[stage]

    def baseline_loss(self) -> float:
        """The Table 2 gains' loss on the full-horizon training batch (the reference for the result)."""
        self.objective(1)  # evaluates the full-horizon baseline once, for the normalisers
        m = self.baseline_metrics[1]
        return float(aggregate_losses(loss_from_metrics(m, self.weights, self.norms[1]), m["diverged"], Aggregate.parse(self.options.aggregate)))

    def programs(self, from_step: int = 0) -> list[tuple]:
        """(function, *arguments) of the programs a run of this tuner compiles from step `from_step`
        on (0: the population search too), in the order it first calls them, for
        `legjax.ahead.CompileAhead`. The arguments stand in by type: the start's gains and φ,
        normalisers of ones."""
        o = self.options
        phi = jnp.asarray(self.space.encode(self.params.gains))
        one = jnp.ones((), dtype=phi.dtype)
        out = []
        for stage in sorted({self.stage(from_step), self.stage(o.steps - 1)}):
            config, params = self._setup(stage)
            out.append((batch_metrics_jit, config, params, self.train_keys))  # the start's metrics: the normalisers
            objective = make_objective(config, params, self.space, self.train_keys, self.weights, Normalisers(one, one, one),
                                       o.mode, Aggregate.parse(o.aggregate))  # fmt: skip
            population = (o.starts, min(o.keep, o.starts)) if from_step == 0 and stage == self.stage(0) and o.starts > 1 else None
            out += objective.programs(phi, population)
        return out

    def initial(self, say: Callable[[str], None] | None = None) -> tuple[TrainState, Any]:
        """The state before the first step: at Table 2, or (with starts > 1) at the best point of the
        multi-start search on the first stage's loss."""
        phi = np.asarray(self.space.encode(self.params.gains))
        record = None
        o = self.options
        first = self.stage(0)
        # Rollouts that diverge under Table 2 are left out of its normalisers; if all do, there are none.
        table2_diverges = self._start_diverges(first)
        if o.starts == 1 and table2_diverges:
            raise ValueError(f"the starting gains diverge on every one of the {o.batch} training rollouts, so they can neither "
                             "start the descent nor normalise its loss; search around them with --starts (e.g. 64)")  # fmt: skip
        if o.starts > 1:
            objective = self.objective(first)
            phis = sample_starts(self.space, phi, o.starts, o.spread, o.population_seed)
            aux = shared_rows(objective.losses, phis)  # in a multi-process run, each process scores a block
            if table2_diverges:
                norm = typical_normalisers(aux)
                if norm is None:
                    raise ValueError(f"every one of the {o.starts} starting points diverges on the training batch; narrow --spread or check the options")
                self.notes.append("the starting (Table 2) gains diverge on the training batch: the loss is normalised by the ISEs of "
                                  "the population's median member, then by those of the point the search chose")  # fmt: skip
                if say:
                    say(f"legjax.tune: {self.notes[-1]}")
                objective = objective._replace(norm=norm)
                aux = None
            phi, record = population_search(objective, self.space, phis, keep=o.keep, steps=o.population_steps, lr=o.lr, clip=o.clip,
                                            spread=o.spread, progress=say, aux=aux)  # fmt: skip
            if table2_diverges:
                self.normaliser_phi = phi
                self._objectives.clear()
        normaliser_phi = None if self.normaliser_phi is None else np.asarray(self.normaliser_phi).tolist()
        state = TrainState(0, phi, phi, 0, 1.0, phi, math.inf, -1, 0, False, [], record, normaliser_phi)
        return state, self.opt_template(0)

    def opt_template(self, step: int):
        """A fresh optimizer state of the stage that step `step` runs in (the structure to restore into)."""
        return self.optimizer(self.stage(step)).init(jnp.asarray(self.space.encode(self.params.gains)))

    def done(self, state: TrainState) -> bool:
        return state.stopped_early or state.step >= self.options.steps

    def _start_diverges(self, stage: int) -> bool:
        return bool(np.all(np.asarray(self.baseline(stage)["diverged"])))

    def restore(self, state: TrainState) -> None:
        """Take over what the state fixed for the loss (a resumed run's normalising point)."""
        if state.normaliser_phi is not None and self.normaliser_phi is None:
            self.normaliser_phi = np.asarray(state.normaliser_phi, dtype=np.float64)
            self._objectives.clear()
            self.notes.append("the starting gains diverge on every training rollout: the loss is normalised by the ISEs of a "
                              "point of the search (restored from the checkpoint)")  # fmt: skip

    def normalise_by(self, phi, state: TrainState | None = None) -> None:
        """Scale the loss by the ISEs of the point φ on every stage whose start diverges on all
        training rollouts (where it does not, the start's ISEs stay the scale), instead of the
        point the search chose; recorded in `state` for a resume. For runs that must share one
        loss (tuning/compare_optimizers.py)."""
        self.normaliser_phi = np.asarray(phi, dtype=np.float64)
        if state is not None:
            state.normaliser_phi = self.normaliser_phi.tolist()
        self._objectives.clear()

    def step(self, state: TrainState, opt_state) -> tuple[TrainState, Any, dict]:
        """One optimiser step; returns the new state and the history row of the evaluated point."""
        t0 = time.perf_counter()
        self.restore(state)
        stage = self.stage(state.step)
        first, length = self.stage_steps(stage)
        phi = jnp.asarray(state.phi)
        if state.step == first:
            opt_state = self.optimizer(stage).init(phi)
            state.scale = 1.0
            if self.normaliser_phi is None and self._start_diverges(stage):
                # The start diverges on every rollout of this stage: its ISEs normalise nothing, the
                # point the descent has reached does instead (kept in the state, so a resume agrees).
                self.normaliser_phi = np.asarray(state.phi)
                state.normaliser_phi = self.normaliser_phi.tolist()
                self._objectives.pop(stage, None)
                self.notes.append(f"the starting gains diverge on every training rollout at T = {self.horizon(stage):g} s: "
                                  f"the loss is normalised by the ISEs of the point step {state.step} starts from")  # fmt: skip
        grad, aux = self.objective(stage)(phi)
        loss = float(aux["loss"])
        mask = np.asarray(aux["diverged_mask"], dtype=bool)
        diverged = int(mask.sum())
        finite = math.isfinite(loss) and bool(jnp.all(jnp.isfinite(grad)))
        if state.step == first:
            state.accepted_mask = mask.tolist()  # the reference at the start of a stage
        # A diverged rollout is out of the loss, so a step may not make any rollout diverge that
        # the last accepted point kept (comparing counts would let it swap which one diverges).
        rejected = (not math.isfinite(loss)) or bool(np.any(mask & ~np.asarray(state.accepted_mask, dtype=bool)))
        row = {
            "step": state.step, "T": self.horizon(stage), "loss": loss,
            "ise_theta1": float(aux["ise_theta1"]), "ise_f": float(aux["ise_f"]),
            "torque_penalty": float(aux["torque_penalty"]), "diverged": diverged,
            "grad_norm": float(jnp.linalg.norm(grad)) if finite else math.nan,
            "lr": float(state.scale * make_schedule(self.options, length)(applied_updates(opt_state))),
            "status": "rejected" if rejected else ("skipped" if not finite else "ok"),
        }  # fmt: skip
        row.update({f"gain_{k}": v for k, v in self.space.describe(state.phi).items()})
        if rejected:
            state.phi = state.accepted_phi
            state.scale *= 0.5
        else:
            state.accepted_phi, state.accepted_diverged, state.accepted_mask = state.phi, diverged, mask.tolist()
            if stage == 1:  # the result is the best point on the full horizon: fewest diverged, then lowest loss
                if diverged < state.best_diverged or (diverged == state.best_diverged and loss < state.best_loss * (1 - 1e-3)):
                    state.best_loss, state.best_phi, state.best_step, state.since_best = loss, state.phi, state.step, 0
                    state.best_diverged = diverged
                else:
                    state.since_best += 1
                    state.stopped_early = state.since_best >= self.options.patience
            with jax.numpy_dtype_promotion("standard"):  # optax mixes its int32 step count with floats
                updates, opt_state = self.optimizer(stage).update(grad, opt_state, phi)
            new_phi = self.space.project(phi + state.scale * updates)
            state.phi = np.asarray(new_phi)
        state.step += 1
        row["seconds"] = time.perf_counter() - t0
        state.history.append(row)
        return state, opt_state, row


def gradient_problem(scheme: str, T: float, batch: int, tune: tuple[str, ...] | None = None) -> tuple[jax.Array, Callable, Callable]:
    """The tuning loss of `scheme` as `legjax.tune` sets it up (Table 2 start, one stage of horizon
    T, `batch` training seeds), for measuring its cost: (φ, loss(φ, checkpoint=None), objective(mode)),
    objective(mode) being the tuner's jitted gradient of `make_objective`."""
    from legjax.tuning.objective import normalisers

    options = TuneOptions(scheme, tune=tune, T=T, short_T=T, batch=batch)
    config, params = options.setup(T)
    space = options.space()
    keys = keys_of(options.train_seeds)
    norm = normalisers(config, params, keys)

    def loss(phi, checkpoint=None):
        m = batch_metrics(config, params._replace(gains=space.decode(phi, params.gains)), keys, checkpoint)
        return aggregate_losses(loss_from_metrics(m, Weights(), norm), m["diverged"])

    def objective(mode: str):  # jitted over φ alone, so that .lower(φ).compile() gives φ ↦ (gradient, aux)
        evaluate = make_objective(config, params, space, keys, Weights(), norm, mode)
        return jax.jit(lambda phi: evaluate(phi))

    return space.encode(params.gains), loss, objective
