"""After tuning: baseline against tuned gains on held-out disturbances, as a table and figures."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from legjax.tuning.objective import batch_metrics_jit, chunked_batch_metrics, loss_from_metrics, normalisers_of

TABLE_METRICS = (
    "loss", "ise_theta1", "ise_theta2", "ise_f", "ise_f_unmasked", "iae_theta1", "itae_theta1", "iae_f",
    "peak_ef", "error_rate_ef", "peak_tau1", "peak_tau2", "saturated_fraction", "torque_penalty",
    "masked_fraction", "diverged",
)  # fmt: skip


def held_out(tuner, tuned_gains) -> dict:
    """Metrics of baseline (Table 2) and tuned gains over the held-out seeds.

    The baseline is the descent's start: Table 2 at the tuner's LESO order, after any bound the
    tuner set. The held-out loss is normalised by the held-out baseline's mean ISEs, so the
    baseline's loss is w_θ + w_f + w_τ·P_τ⁰ and a ratio below 0.5 means the tuned gains halve it;
    when the baseline diverges, by those of the point the population search chose, as in training.
    """
    from legjax.tuning.batches import heldout_batch

    keys = heldout_batch(tuner.options)  # the test seeds' keys, or held-out scenarios (MODEL.md §9)
    config, params = tuner.config, tuner.params
    metrics = {"baseline": chunked_batch_metrics(config, params, keys),
               "tuned": chunked_batch_metrics(config, params._replace(gains=tuned_gains), keys)}  # fmt: skip
    norm = normalisers_of(metrics["baseline"])
    if tuner.normaliser_phi is not None and bool(np.all(np.asarray(metrics["baseline"]["diverged"]))):
        # the start diverges on every seed: the loss is scaled as in training
        chosen = params._replace(gains=tuner.space.decode(jnp.asarray(tuner.normaliser_phi), params.gains))
        norm = normalisers_of(chunked_batch_metrics(config, chosen, keys))
    out = {}
    for name, m in metrics.items():
        m = {k: np.asarray(v) for k, v in m.items()}
        m["loss"] = np.asarray(loss_from_metrics(m, tuner.weights, norm, params.torque_limit))
        out[name] = m
    return out


MISMATCH_DRAWS = 64  # plants per mismatch condition of the held-out table
MISMATCH = 0.2
DELAY_MISMATCH = 0.1


def conditions(options) -> list[dict]:
    """The held-out conditions beyond the one trained on: both Smith predictors (sp), ±20 %
    plant mismatch (model predictor for sp) and the other force sensor. Each is a dict of
    `TuneOptions` fields to replace plus a label."""
    other_sensor = "ideal" if options.force_sensor != "ideal" else "lowpass"
    predictors = ("oracle", "model") if options.scheme == "sp" else (options.predictor,)
    out = [{"label": f"{p} predictor" if options.scheme == "sp" else "nominal plant", "predictor": p, "mismatch": 0.0,
            "force_sensor": options.force_sensor} for p in predictors]  # fmt: skip
    robust = "model" if options.scheme == "sp" else options.predictor
    out.append({"label": f"±{MISMATCH:.0%} mismatch" + (", model predictor" if options.scheme == "sp" else ""),
                "predictor": robust, "mismatch": MISMATCH, "force_sensor": options.force_sensor})  # fmt: skip
    if options.nominal_delay > 0:  # the true sensor delay off the predictor's / the design's by up to ±10 %
        out.append({"label": f"sensor delay ±{DELAY_MISMATCH:.0%}" + (", model predictor" if options.scheme == "sp" else ""),
                    "predictor": robust, "mismatch": 0.0, "delay_mismatch": DELAY_MISMATCH, "force_sensor": options.force_sensor})  # fmt: skip
    out.append({"label": f"{other_sensor} force sensor" + (f", {options.predictor} predictor" if options.scheme == "sp" else ""),
                "predictor": options.predictor, "mismatch": 0.0, "force_sensor": other_sensor})  # fmt: skip
    for c in out:
        c["label"] += f" ({c['force_sensor']} force sensing)" if c["force_sensor"] == options.force_sensor and "force sensor" not in c["label"] else ""
    return out


def held_out_conditions(tuner, tuned_gains) -> list[dict]:
    """Tuned gains against the paper's Table 2 (its order N and k_pv = 0, the paper's structure)
    under each of `conditions`: mean and 95th percentile of ISE θ1, mean ISE f, saturated
    fraction and diverged count. Nominal conditions use the held-out seeds; mismatch conditions
    MISMATCH_DRAWS plants (or sensor delays) drawn from the keys of seeds 1000·seed + 500 + i, on
    the plant's (delay's) own stream."""
    import dataclasses

    from legjax.config import default_params
    from legjax.studies.draws import perturbed_delays, perturbed_plants
    from legjax.tuning.objective import PlantBatch

    options = tuner.options
    rows = []
    for c in conditions(options):
        o = dataclasses.replace(options, predictor=c["predictor"], force_sensor=c["force_sensor"], delay_mismatch=c.get("delay_mismatch", 0.0),
                                force_bandwidth=options.force_bandwidth if c["force_sensor"] == "lowpass" else None)  # fmt: skip
        config, params = o.setup(options.T)
        paper = dataclasses.replace(o, order=None)
        paper_config, paper_params = paper.setup(options.T)
        paper_params = paper_params._replace(gains=default_params(paper_config).gains)
        perturbed = c["mismatch"] or o.delay_mismatch
        n = MISMATCH_DRAWS if perturbed else options.test
        keys = jnp.stack([jax.random.PRNGKey(1000 * options.seed + 500 + i) for i in range(n)])
        batch = keys
        if perturbed:
            delays = perturbed_delays(keys, o.nominal_delay, o.delay_mismatch) if o.delay_mismatch else None
            batch = PlantBatch(keys, perturbed_plants(keys, params.plant.p, c["mismatch"]), delays)
        row = {"condition": c["label"], "n": n}
        for name, (cfg, prm) in (("table2", (paper_config, paper_params)), ("tuned", (config, params._replace(gains=tuned_gains)))):
            m = {k: np.asarray(v) for k, v in batch_metrics_jit(cfg, prm, batch).items()}
            ok = ~m["diverged"]
            some = bool(np.any(ok))  # None (JSON null, an empty CSV cell) when every rollout diverged
            row[f"{name}_ise_theta1_mean"] = float(np.mean(m["ise_theta1"][ok])) if some else None
            row[f"{name}_ise_theta1_p95"] = float(np.percentile(m["ise_theta1"][ok], 95)) if some else None
            row[f"{name}_ise_f_mean"] = float(np.mean(m["ise_f"][ok])) if some else None
            row[f"{name}_saturated_pct"] = float(100 * np.mean(m["saturated_fraction"][ok])) if some else None
            row[f"{name}_diverged"] = int(np.sum(m["diverged"]))
        rows.append(row)
    return rows


def format_conditions(rows: list[dict], baseline: str = "Table 2") -> str:
    """baseline: what the untuned column is ('Table 2', or 'hand-set' for rhmpc, which the paper lacks)."""
    head = (f"{'condition':<60}{'n':>4} | {'ISE θ1 mean':>11}{'p95':>9}{'ISE f':>10}{'sat %':>7}{'div':>4} | "
            f"{baseline + ' θ1':>11}{'div':>4}")  # fmt: skip
    what = "the paper's gains and structure" if baseline == "Table 2" else "the starting weights"
    lines = [f"held-out conditions: tuned | {baseline} ({what}); means over the rollouts that did not diverge", head]
    def num(value, width: int, spec: str = ".4g") -> str:
        return f"{'—':>{width}}" if value is None else f"{value:>{width}{spec}}"

    for r in rows:
        lines.append(f"{r['condition']:<60}{r['n']:>4} | {num(r['tuned_ise_theta1_mean'], 11)}{num(r['tuned_ise_theta1_p95'], 9)}"
                     f"{num(r['tuned_ise_f_mean'], 10)}{num(r['tuned_saturated_pct'], 7, '.3f')}{r['tuned_diverged']:>4} | "
                     f"{num(r['table2_ise_theta1_mean'], 11)}{r['table2_diverged']:>4}")  # fmt: skip
    return "\n".join(lines)


def table_rows(results: dict) -> list[dict]:
    """Per metric: the baseline's and the tuned gains' means over the seeds that did not diverge
    (as the training loss counts them; NaN if every seed diverged) and 'diverged', a count."""
    def mean(m, metric):  # a NaN (the peak of a window no sample entered) is no value
        values = np.asarray(m[metric])[~np.asarray(m["diverged"], dtype=bool)]
        values = values[~np.isnan(values)] if np.issubdtype(values.dtype, np.floating) else values
        return float(np.mean(values)) if values.size else math.nan

    rows = []
    for metric in TABLE_METRICS:
        base, tuned = results["baseline"][metric], results["tuned"][metric]
        if metric == "diverged":
            b, t = float(np.sum(base)), float(np.sum(tuned))
        else:
            b, t = mean(results["baseline"], metric), mean(results["tuned"], metric)
        ratio = t / b if b != 0 else (1.0 if t == 0 else math.inf)
        rows.append({"metric": metric, "baseline": b, "tuned": t, "ratio": ratio})
    return rows


def format_table(rows: list[dict], n_seeds: int, what: str = "seeds") -> str:
    lines = [f"held-out evaluation over {n_seeds} {what} (mean over the {what} that did not diverge; 'diverged' counts them; "
             "baseline: the starting gains)",
             f"{'metric':<20}{'baseline':>14}{'tuned':>14}{'ratio':>10}"]  # fmt: skip
    for r in rows:
        lines.append(f"{r['metric']:<20}{r['baseline']:>14.6g}{r['tuned']:>14.6g}{r['ratio']:>10.4g}")
    return "\n".join(lines)


def plot_before_after(path, base, tuned, torque_limit: float | None, title: str, baseline: str = "Table 2", zoom_force: bool = False) -> None:
    """θ1, f, e_f and τ against time on one held-out seed, the baseline (Table 2, dashed) and tuned
    (solid) on the same axes. zoom_force: the e_f panel's scale set by the tuned run's errors
    after 10 s (where the start-up is over), so that they stay readable beside a worse baseline."""
    from matplotlib.figure import Figure  # no pyplot: no backend to select, no global figure registry

    from legjax.io import atomic_path

    t = np.asarray(base.t)
    runs = ((base, "C7", "--", baseline), (tuned, None, "-", "tuned"))
    fig = Figure(figsize=(9, 10.5), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    ax = axes[0]
    # The references on top (zorder 3): the tuned run's noisy traces would otherwise hide them.
    ax.plot(t, np.asarray(base.theta_ref)[:, 0], "k:", lw=1.2, label=r"$\theta_{1d}$", zorder=3)
    for traj, color, ls, label in runs:
        ax.plot(t, np.asarray(traj.theta)[:, 0], color=color or "C0", ls=ls, lw=1.3, label=label)
    ax.set_ylabel(r"$\theta_1$ (rad)")
    ax.legend(loc="upper right")
    ax = axes[1]
    ax.plot(t, np.asarray(base.f_ref), "k:", lw=1.2, label=r"$f_d$", zorder=3)
    for traj, color, ls, label in runs:
        ax.plot(t, np.where(np.asarray(traj.regular), np.asarray(traj.f), np.nan), color=color or "C1", ls=ls, lw=1.3, label=label)
    span = 1.6 * np.abs(np.asarray(base.f_ref)).max()
    ax.set_ylim(-span, span)
    ax.set_ylabel("f (N), regular set")
    ax.legend(loc="upper right")
    ax = axes[2]
    for traj, color, ls, label in runs:
        e = np.where(np.asarray(traj.regular), np.asarray(traj.f_ref) - np.asarray(traj.f), np.nan)
        ax.plot(t, e, color=color or "C1", ls=ls, lw=1.2, label=label)
    if zoom_force:
        e = np.where(np.asarray(tuned.regular) & (t >= 10.0), np.asarray(tuned.f_ref) - np.asarray(tuned.f), np.nan)
        if np.any(np.isfinite(e)):
            span = 2.0 * max(float(np.nanpercentile(np.abs(e), 99)), 1e-3)
            ax.set_ylim(-span, span)
            ax.text(0.01, 0.95, "scaled to twice the tuned run's 99th-percentile |e_f| after 10 s; larger values clipped",
                    transform=ax.transAxes, va="top", fontsize=8)
    ax.set_ylabel(r"$e_f = f_d - f$ (N)")
    ax.legend(loc="upper right")
    ax = axes[3]
    for j, color in ((0, "C0"), (1, "C3")):
        ax.plot(t, np.asarray(base.tau)[:, j], color=color, ls="--", lw=1.0, alpha=0.6, label=rf"$\tau_{j + 1}$ {baseline}")
        ax.plot(t, np.asarray(tuned.tau)[:, j], color=color, lw=1.3, label=rf"$\tau_{j + 1}$ tuned")
    if torque_limit is not None:
        for sign in (1, -1):
            ax.axhline(sign * torque_limit, color="k", ls=":", lw=1.0)
        peak = max(np.abs(np.asarray(tuned.tau)).max(), torque_limit)
        ax.set_ylim(-1.6 * peak, 1.6 * peak)
    ax.set_ylabel(r"commanded $\tau$ (N·m)")
    ax.set_xlabel("t (s)")
    ax.legend(loc="upper right", ncol=2, fontsize=8)
    fig.suptitle(title, fontsize=9 if len(title) > 110 else None)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def plot_history(path, history: list[dict], title: str, baseline: str = "Table 2") -> None:
    from matplotlib.figure import Figure

    from legjax.io import atomic_path

    steps = np.array([r["step"] for r in history])
    loss = np.array([r["loss"] for r in history])
    horizon = np.array([r["T"] for r in history])
    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    for T in np.unique(horizon):
        sel = horizon == T
        ax.semilogy(steps[sel], loss[sel], "o-", ms=3, label=f"training loss, T = {T:g} s")
    rejected = np.array([r["status"] != "ok" for r in history])
    if rejected.any():
        ax.semilogy(steps[rejected], loss[rejected], "rx", label="rejected / skipped step")
    ax.set_xlabel("step")
    ax.set_ylabel(f"loss ({baseline} = 2 + torque penalty)")
    ax.legend()
    ax.set_title(title)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
