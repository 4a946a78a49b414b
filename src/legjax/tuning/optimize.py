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

from legjax.checks import InputError
from legjax.config import Config, Params
from legjax.force_loop import KF_MARGIN, sampled_kf_limit
from legjax.tuning.batches import train_batch
from legjax.tuning.objective import (
    Aggregate,
    Normalisers,
    Weights,
    aggregate_losses,
    batch_metrics_jit,
    loss_from_metrics,
    make_objective,
    normalisers_of,
    robust_penalty,
    start_metrics,
)
from legjax.tuning.options import TuneOptions
from legjax.tuning.population import population_search, sample_starts, shared_rows, typical_normalisers
from legjax.tuning.space import check_start_inside
from legjax.tuning.state import TrainState, applied_updates, make_optimizer, make_schedule

KI_START = 100.0  # 1/s: the start of a tuned K_i (docs/tuning.md)
TF_START = 2.0  # s: the start of a tuned Smith filter, the predictor's delay D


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
        self.weights = Weights(*options.weights, robust=options.robust())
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
        from legjax.gains import gains_from_dict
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
            raise InputError(f"--start {path!r} holds {scheme!r} gains; scheme {self.options.scheme!r} starts from its own or (LADRC) smc's")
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
        limit = sampled_kf_limit(self.config, self.params)
        if limit is None or not hasattr(self.params.gains, "Kf"):
            return
        gains = self.params.gains  # SMCGains and LADRCSMCGains both hold Kf
        start = float(gains.Kf)
        kf = next((t for t in self.space.tunables if t.label == "Kf"), None)
        if kf is None:
            if start >= limit:
                raise InputError(f"K_f = {start:.4g} is not tuned (--tune) and the {self.config.force_sensor} force sensor's loop is "
                                 f"unstable for K_f ≥ {limit:.4g}; tune Kf as well")  # fmt: skip
            return
        user_bound = any(n == "Kf" for n, _, _ in self.options.bounds)
        upper = kf.upper if user_bound else min(kf.upper, KF_MARGIN * limit)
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
            metrics = self.baseline_metrics[stage] if reference is params else start_metrics(config, reference, self.train_keys)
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
            self.baseline_metrics[stage] = start_metrics(config, params, self.train_keys)
        return self.baseline_metrics[stage]

    def baseline_loss(self) -> float:
        """The Table 2 gains' loss on the full-horizon training batch (the reference for the result)."""
        self.objective(1)  # evaluates the full-horizon baseline once, for the normalisers
        m = self.baseline_metrics[1]
        config, params = self._setup(1)
        loss = aggregate_losses(loss_from_metrics(m, self.weights, self.norms[1], params.torque_limit), m["diverged"],
                                Aggregate.parse(self.options.aggregate))  # fmt: skip
        if self.weights.robust is not None:  # the start's robustness term, as every loss the tuner scores has it
            loss = loss + robust_penalty(config, params, self.weights.robust)[0]
        return float(loss)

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
            out += objective.programs(phi, o.starts if from_step == 0 and stage == self.stage(0) and o.starts > 1 else None)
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
            raise InputError(f"the starting gains diverge on every one of the {o.batch} training rollouts, so they can neither "
                             "start the descent nor normalise its loss; search around them with --starts (e.g. 64)")  # fmt: skip
        if o.starts > 1:
            objective = self.objective(first)
            phis = sample_starts(self.space, phi, o.starts, o.spread, o.population_seed)
            aux = shared_rows(objective.losses, phis)  # in a multi-process run, each process scores a block
            if table2_diverges:
                norm = typical_normalisers(aux)
                if norm is None:
                    raise InputError(f"every one of the {o.starts} starting points diverges on the training batch; narrow --spread or check the options")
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
        if "robust_penalty" in aux:  # what the robustness term costs, and the largest M_s over its delays
            row.update(robust_penalty=float(aux["robust_penalty"]), ms=float(aux["ms"]))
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


