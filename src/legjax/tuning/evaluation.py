"""The evaluation protocol of a tuned controller in a scenario family (MODEL.md §9, docs/tuning.md).

Held out: `test` scenarios of the family from the held-out stream (`batches.HELDOUT_STREAM`, which
training never draws from) and the corner set (every plant factor at 0.8 or 1.2 times the true
delay at 0.8·D' and 1.2·D', the other knobs at the paper's values). Beside the tuned controller,
the ablations: (a) the same gains with the outer feedback cut (the LESO sees the prediction only);
(b) tuned smc alone, where a gains file is given; (c) Table 2 in the paper's structure, under the
paper's ideal force sensing and with K_f = 9.03 (0.9 × the sampled loop's limit) under the lowpass
sensor. Every metric is summarised by its mean, p50, p95, p99 and max over the runs that did not
diverge, beside the divergence count.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from legjax.force_loop import KF_MARGIN, sampled_kf_limit
from legjax.tuning.objective import ScenarioBatch, batch_metrics_jit, chunked_batch_metrics

SUMMARY_METRICS = ("ise_theta1", "ise_theta1_settled", "ise_f", "peak_tau_commanded", "saturated_fraction")
STATISTICS = ("mean", "p50", "p95", "p99", "max")
CORNER_STREAM = 0xC0F


def summarise(m: dict) -> dict:
    """{metric: {mean, p50, p95, p99, max}} over the non-diverged runs, plus n and diverged."""
    m = {k: np.asarray(v) for k, v in m.items()}
    m["peak_tau_commanded"] = np.maximum(m["peak_tau1"], m["peak_tau2"])
    ok = ~m["diverged"].astype(bool)
    out = {"n": int(ok.size), "diverged": int((~ok).sum())}
    for name in SUMMARY_METRICS:
        out[name] = statistics(m[name][ok])
    return out


def statistics(values) -> dict:
    """{mean, p50, p95, p99, max} of values (NaN for none)."""
    v = np.asarray(values, dtype=np.float64)
    if not v.size:
        return {s: math.nan for s in STATISTICS}
    q = np.percentile(v, (50, 95, 99))
    return {"mean": float(v.mean()), "p50": float(q[0]), "p95": float(q[1]), "p99": float(q[2]), "max": float(v.max())}


def corner_batch(seed: int, dtype=None) -> ScenarioBatch:
    from legjax.scenarios import corner_knobs

    knobs = corner_knobs(dtype=dtype)
    base = jax.random.fold_in(jax.random.PRNGKey(seed), CORNER_STREAM)
    keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(knobs.theta1_0.shape[0]))
    return ScenarioBatch(keys, knobs)


def _paper_structure(options, force_sensor: str, kf: float | None):
    """Table 2 (order N = 4, k_pv = 0, absolute ẑ(0), the proportional force law) in the run's
    family, under `force_sensor`."""
    from legjax.config import default_params

    paper = dataclasses.replace(options, order=None, z0_mode="absolute", force_law="proportional", force_reference="direct", force_samples="all", command_scaling=False,
                                force_decoupling=False, force_sensor=force_sensor,
                                force_bandwidth=options.force_bandwidth if force_sensor == "lowpass" else None)  # fmt: skip
    config, params = paper.setup(options.T)
    gains = default_params(config).gains
    if kf is not None:
        gains = gains._replace(Kf=jnp.asarray(kf))
    return config, params._replace(gains=gains)


def smc_variant(options, path: str):
    """(Config, Params) of a tuned smc gains file in the run's family and force sensing, its force
    law the one its K_i implies, its force reference, samples, scaling and decoupling the file's."""
    from legjax.gains import gains_from_dict
    from legjax.io import load_gains_file, load_gains_structure

    values = load_gains_file(path, "smc")
    law = "integral" if float(values.get("Ki", 0.0)) != 0.0 else "proportional"
    structure = load_gains_structure(path)
    reference = structure.get("force_reference", "direct")
    samples = structure.get("force_samples", "all") if law == "integral" else "all"
    scaling = bool(structure.get("command_scaling", False))
    decoupling = bool(structure.get("force_decoupling", False))
    # Equal budgets: the run's torque limit (sp saturates by default) and force sensing.
    smc = dataclasses.replace(options, scheme="smc", order=None, predictor="oracle", delay=None, z0_mode="absolute", force_law=law,
                              force_reference=reference, force_samples=samples, command_scaling=scaling, force_decoupling=decoupling, smith_filter=False, saturation=options.effective_saturation)  # fmt: skip
    config, params = smc.setup(options.T)
    return config, params._replace(gains=gains_from_dict("smc", values))


def variants(tuner, tuned_gains) -> dict:
    """{label: (Config, Params)} of the tuned controller and its ablations."""
    options = tuner.options
    config, params = tuner.config, tuner.params._replace(gains=tuned_gains)
    out = {"tuned": (config, params)}
    if config.scheme == "sp":
        out["tuned, outer feedback cut"] = (dataclasses.replace(config, outer_feedback="cut"), params)
    if options.baseline_smc:
        out["tuned smc alone"] = smc_variant(options, options.baseline_smc)
    if config.scheme in ("ladrc4", "sp"):
        out["Table 2, ideal force sensing"] = _paper_structure(options, "ideal", None)
        if options.force_sensor == "lowpass":
            kf = round(KF_MARGIN * sampled_kf_limit(config, params), 2)
            out[f"Table 2, K_f = {kf:.3g}, lowpass"] = _paper_structure(options, "lowpass", kf)
    return out


def evaluate(tuner, tuned_gains, say=None) -> dict:
    """The held-out and corner summaries of every variant, the tuned controller's paper-scenario
    numbers under its own force sensing, and the raw held-out metrics of the tuned one."""
    from legjax.tuning.batches import heldout_batch

    say = say or (lambda text: None)
    options = tuner.options
    heldout = heldout_batch(options)
    corners = corner_batch(options.seed, np.asarray(heldout.knobs.theta1_0).dtype)
    rows, raw = [], {}
    for label, (config, params) in variants(tuner, tuned_gains).items():
        for name, batch in (("held-out", heldout), ("corners", corners)):
            say(f"legjax.tune: evaluating {label} on the {name} set ({batch.keys.shape[0]} scenarios)")
            m = chunked_batch_metrics(config, params, batch)  # one program for both sets
            if label == "tuned":
                raw[name] = {k: np.asarray(v) for k, v in m.items()}
            rows.append({"controller": label, "set": name, **summarise(m)})
    say(f"legjax.tune: evaluating tuned on the paper scenario ({options.force_sensor} force sensing, 16 seeds)")
    m = batch_metrics_jit(*_paper_scenario(options, tuned_gains))
    rows.append({"controller": "tuned", "set": "paper scenario", **summarise(m)})
    floor = force_floor_row(tuner.config, tuner.params, heldout, options.family)
    if floor is not None:
        rows.append(floor)
    return {"rows": rows, "raw": raw, "heldout": heldout, "corners": corners}


def _paper_scenario(options, gains):
    """(Config, Params, keys) of the paper's one scenario (its 16 held-out seeds) with these gains,
    in the run's structure and force sensing."""
    from legjax.tuning.batches import keys_of

    config, params = dataclasses.replace(options, scenario="paper", knobs=()).setup(options.T)
    return config, params._replace(gains=gains), keys_of([1000 * options.seed + 500 + i for i in range(16)])


def programs(tuner) -> list[tuple]:
    """(function, *arguments) of the programs `report.held_out` and `evaluate` compile (one per
    variant for both sets, the paper scenario's), the adversary's and the figure's, for
    `legjax.ahead`; the start's gains stand in for the tuned ones."""
    from legjax.rollout import rollout_program
    from legjax.scenarios import apply
    from legjax.studies.adversary import programs as adversary_programs
    from legjax.tuning.batches import heldout_batch
    from legjax.tuning.objective import EVALUATION_CHUNK

    options = tuner.options
    heldout = heldout_batch(options)
    chunk = jax.tree_util.tree_map(lambda v: v[:EVALUATION_CHUNK], heldout)
    if not options.scenario_varies:  # held_out's program alone (the conditions build Configs of their own)
        return [(batch_metrics_jit, tuner.config, tuner.params, chunk)]
    found = variants(tuner, tuner.params.gains)
    corners = corner_batch(options.seed, np.asarray(heldout.knobs.theta1_0).dtype)  # the same program as a chunk of 64 held-out
    out = [(batch_metrics_jit, config, params, batch) for config, params in found.values() for batch in (chunk, corners)]
    out.append((batch_metrics_jit, *_paper_scenario(options, tuner.params.gains)))
    if options.adversary:
        out += adversary_programs(tuner.config, tuner.params, options.family, heldout.keys, heldout.knobs)
    knobs = jax.tree_util.tree_map(lambda v: v[0], heldout.knobs)
    for label in ("Table 2, ideal force sensing", "tuned"):  # tune_finish.plot_scenario's two rollouts
        if label in found:
            config, params = found[label]
            out.append(rollout_program(config, apply(params, knobs), heldout.keys[0]))
    return out


FLOOR_LABEL = "force floor (any causal controller)"


def force_floor_row(config, params, batch: ScenarioBatch, family) -> dict | None:
    """The held-out set's force floor (`legjax.studies.force_floor`: the regular-set ISE f that
    no causal controller with this sampled force sensor goes below, in expectation, along the
    reference) as a row of the table with ISE f alone; None under ideal force sensing or a
    disturbance other than 'uniform'."""
    from legjax.scenarios import apply
    from legjax.studies.force_floor import force_floor

    if config.force_sensor == "ideal" or config.disturbance != "uniform":
        return None
    floors = jax.jit(jax.vmap(lambda knobs: force_floor(config, apply(params, knobs, family))))(batch.knobs)
    row = {name: statistics(floors if name == "ise_f" else ()) for name in SUMMARY_METRICS}
    return {"controller": FLOOR_LABEL, "set": "held-out", "n": int(floors.shape[0]), "diverged": 0, **row}


def format_rows(rows: list[dict]) -> str:
    head = f"{'controller':36s} {'set':15s} {'div':>7s} | {'ISE θ1 mean/p95/max':>26s} | {'settled ISE θ1 p50/p95/max':>28s} | " \
           f"{'ISE f p50/p95':>15s} | {'peak τ p99/max':>13s}"  # fmt: skip
    lines = [head, "-" * len(head)]
    for r in rows:
        def g(metric, *stats):
            values = [r[metric][s] for s in stats]
            return "—" if all(math.isnan(v) for v in values) else "/".join(f"{v:.3g}" for v in values)

        lines.append(f"{r['controller']:36s} {r['set']:15s} {r['diverged']:>3d}/{r['n']:<3d} | {g('ise_theta1', 'mean', 'p95', 'max'):>26s} | "
                     f"{g('ise_theta1_settled', 'p50', 'p95', 'max'):>28s} | {g('ise_f', 'p50', 'p95'):>15s} | "
                     f"{g('peak_tau_commanded', 'p99', 'max'):>13s}")  # fmt: skip
    return "\n".join(lines)


def flat_rows(rows: list[dict]) -> list[dict]:
    """One CSV row per (controller, set): metric_statistic columns."""
    out = []
    for r in rows:
        flat = {"controller": r["controller"], "set": r["set"], "n": r["n"], "diverged": r["diverged"]}
        for name in SUMMARY_METRICS:
            for s in STATISTICS:
                flat[f"{name}_{s}"] = r[name][s]
        out.append(flat)
    return out
