"""The end of a tuning run: the tuned gains judged on what the tuner never saw (held-out scenarios,
the corner plants, the ablations, the adversary's worst case, the conditions table) and the
run's figures, written beside gains.json.
"""

import json
import time
from pathlib import Path

import numpy as np

from legjax.tune_args import INNER_DIR, versions
from legjax.tune_console import Say, phase


def scenario_evaluation(tuner, tuned, out: Path, say) -> dict:
    """Held-out scenarios and corners for the tuned gains and the ablations, then the adversary;
    printed, and written to heldout_scenarios.csv (one row per controller and set)."""
    from legjax.io import write_csv
    from legjax.tuning.evaluation import evaluate, flat_rows, format_rows

    options = tuner.options
    with phase("scenario evaluation (held-out, corners, ablations)"):
        evaluation = evaluate(tuner, tuned, say)
    print(format_rows(evaluation["rows"]))
    write_csv(out / "heldout_scenarios.csv", flat_rows(evaluation["rows"]))
    raw = evaluation["raw"]["held-out"]
    scores = np.where(raw["diverged"], np.inf, raw["ise_theta1_settled"])
    evaluation["random_worst"] = {"metric": "ise_theta1_settled", "value": float(np.max(scores)), "index": int(np.argmax(scores))}
    evaluation["adversary"] = None
    if options.adversary:
        from legjax.studies.adversary import worst_case

        say("legjax.tune: searching the worst scenario by gradient ascent on the plant, delay, bias and load knobs")
        heldout = evaluation["heldout"]
        params = tuner.params._replace(gains=tuned)
        with phase("adversary"):
            worst = worst_case(tuner.config, params, options.family, heldout.keys, heldout.knobs, scores, progress=say)
        evaluation["adversary"] = worst
        state = "diverges" if worst["diverged"] else f"{worst['metric']} {worst['value']:.4g}"
        print(f"worst case found by gradient (from held-out scenario {worst['start_index']}): {state}; "
              f"worst random draw {evaluation['random_worst']['value']:.4g}; knobs {json.dumps(worst['knobs'])}")
    return evaluation


def figure_baseline(options, baseline: str = "Table 2"):
    """(Config, Params, label) of before_after.png's "before" outside the scenario families: the
    paper's Table 2 in the paper's structure (its LESO order, k_pv = 0) under the run's conditions,
    what the tuning improves on even where the search started elsewhere (the paper's force
    reference, 'direct'). Under a sampled force sensor Table 2's K_f = 140 is unstable by
    construction, so K_f is then the default bound the tuner moves a start to, 90 % of the sampled
    loop's limit (`Tuner._bound_sampled_force_loop`; a --bound of the user's is not followed here),
    and the label says so."""
    import dataclasses

    import jax.numpy as jnp

    from legjax.config import default_params
    from legjax.force_loop import KF_MARGIN, sampled_kf_limit

    config, params = dataclasses.replace(options, order=None, delay_mismatch=0.0, force_reference="direct", force_samples="all",
                                         command_scaling=False, force_decoupling=False).setup(options.T)
    gains, label = default_params(config).gains, baseline
    limit = sampled_kf_limit(config, params)
    if limit is not None and hasattr(gains, "Kf") and float(gains.Kf) > KF_MARGIN * limit:
        gains = gains._replace(Kf=jnp.asarray(KF_MARGIN * limit, dtype=gains.Kf.dtype))
        label = f"{baseline}, K_f = {KF_MARGIN * limit:.3g}"
    return config, params._replace(gains=gains), label


def plot_scenario(tuner, tuned, evaluation, path: Path, limit) -> None:
    """Table 2 in a fair setting (the paper's structure under ideal force sensing) and the tuned
    gains, over the first held-out scenario, its knobs in the title."""
    import jax

    from legjax.rollout import rollout
    from legjax.scenarios import apply
    from legjax.tuning.evaluation import variants
    from legjax.tuning.report import plot_before_after

    heldout = evaluation["heldout"]
    knobs = jax.tree_util.tree_map(lambda v: v[0], heldout.knobs)
    key = heldout.keys[0]
    found = variants(tuner, tuned)
    base_config, base_params = found["Table 2, ideal force sensing"] if "Table 2, ideal force sensing" in found else found["tuned"]
    base = rollout(base_config, apply(base_params, knobs), key)
    tuned_traj = rollout(tuner.config, apply(tuner.params._replace(gains=tuned), knobs), key)
    k = {n: np.asarray(v) for n, v in knobs._asdict().items()}
    title = (f"held-out scenario 0: θ1(0)={float(k['theta1_0']):.2f}, a={float(k['ref_amplitude']):.2f}, ω={float(k['ref_omega']):.2f}, "
             f"A={float(k['disturbance_amplitude']):.1f} N·m, load={np.round(k['load'], 1).tolist()} @ {float(k['load_time']):.1f} s,\n"
             f"bias={float(k['encoder_bias']):+.3f} rad, p×{np.round(k['plant_factors'], 2).tolist()}, D={float(k['delay_factor']) * tuner.options.nominal_delay:.2f} s; "
             f"Table 2 with ideal force sensing (dashed) vs tuned ({tuner.config.force_sensor})")  # fmt: skip
    plot_before_after(path, base, tuned_traj, limit, title, "Table 2 (ideal f)", zoom_force=True)


def finish(tuner, state, out: Path, elapsed: float, say: Say) -> int:
    import jax
    import jax.numpy as jnp

    from legjax.gains import PAPER_NAMES, gains_to_dict
    from legjax.io import git_commit, json_safe, write_csv, write_json
    from legjax.rollout import rollout
    from legjax.tuning.report import (
        MISMATCH_DRAWS,
        format_conditions,
        format_table,
        held_out,
        held_out_conditions,
        plot_before_after,
        plot_history,
        table_rows,
    )

    options = tuner.options
    tuned = tuner.space.decode(jnp.asarray(state.best_phi), tuner.params.gains)
    baseline = "hand-set" if options.scheme == "rhmpc" else "Table 2"  # rhmpc is not in the paper
    what = f"{options.scenario} scenarios" if options.scenario_varies else "seeds"
    say(f"legjax.tune: evaluating {baseline} and tuned gains on {options.test} held-out {what}")
    with phase("held-out (start and tuned)"):
        results = held_out(tuner, tuned)
    rows = table_rows(results)
    print(format_table(rows, options.test, "scenarios" if options.scenario_varies else "seeds"))
    write_csv(out / "heldout.csv", rows)
    condition_rows = None
    evaluation = None
    if options.scenario_varies:  # MODEL.md §9's protocol: held-out scenarios, corners, ablations, the worst case
        evaluation = scenario_evaluation(tuner, tuned, out, say)
    elif options.conditions:
        say(f"legjax.tune: evaluating both under the held-out conditions (mismatch: {MISMATCH_DRAWS} plants)")
        with phase("held-out conditions"):
            condition_rows = held_out_conditions(tuner, tuned)
        print(format_conditions(condition_rows, baseline))
        write_csv(out / "heldout_conditions.csv", condition_rows)
    limit = float(tuner.params.torque_limit) if tuner.config.saturation else None
    with phase("figures"):
        if evaluation is not None:
            plot_scenario(tuner, tuned, evaluation, out / "before_after.png", limit)
        else:
            key = jax.random.PRNGKey(options.test_seeds[0])
            # "Before" is the paper's Table 2 in the paper's structure (its LESO order, k_pv = 0), under
            # the run's conditions: what the tuning improves on, even where the search started elsewhere.
            paper_config, paper_params, label = figure_baseline(options, baseline)
            base_traj = rollout(paper_config, paper_params, key)
            tuned_traj = rollout(tuner.config, tuner.params._replace(gains=tuned), key)
            title = f"{PAPER_NAMES[options.scheme]}: {label} vs tuned, held-out seed {options.test_seeds[0]}, {tuner.config.force_sensor} force sensing"
            plot_before_after(out / "before_after.png", base_traj, tuned_traj, limit, title, label)
        plot_history(out / "loss.png", state.history, f"{options.scheme}: training loss", baseline)
    # gains.json comes last: its presence means the run finished, so an interrupted one resumes.
    run_info = json.loads((out / "run.json").read_text())
    losses = {r["metric"]: r for r in rows}["loss"]
    write_json(out / "gains.json", json_safe({
        "scheme": options.scheme,
        "gains": gains_to_dict(tuned),
        # What the gains mean: `simulate --gains` and `mc --gains` replay the loop with this structure.
        "structure": {"order": tuner.config.order, "z0_mode": tuner.config.z0_mode, "force_law": tuner.config.force_law,
                      "force_reference": tuner.config.force_reference, "force_samples": tuner.config.force_samples,
                      "command_scaling": tuner.config.command_scaling, "force_decoupling": tuner.config.force_decoupling,
                      "smith_filter": tuner.config.smith_filter},
        "baseline_gains": gains_to_dict(tuner.params.gains),
        "tuned": tuner.space.labels,
        "loss": {
            "train_best": state.best_loss, "train_best_step": state.best_step,
            "train_baseline": tuner.baseline_loss(),
            "heldout_baseline": losses["baseline"], "heldout_tuned": losses["tuned"], "heldout_ratio": losses["ratio"],
        },
        "heldout_diverged": {"baseline": int(np.sum(results["baseline"]["diverged"])), "tuned": int(np.sum(results["tuned"]["diverged"]))},
        "heldout_conditions": condition_rows,
        "scenario_evaluation": None if evaluation is None else {k: evaluation[k] for k in ("rows", "adversary", "random_worst")},
        "population": state.population,
        "notes": tuner.notes,
        "train_seeds": options.train_seeds, "test_seeds": options.test_seeds,
        "steps_run": state.step, "stopped_early": state.stopped_early,
        "command": run_info["command"], "options": run_info["options"],
        "versions": versions(), "git_commit": git_commit(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "elapsed_s": elapsed,
    }))  # fmt: skip
    written = ["gains.json", "history.csv", "heldout.csv"]
    written += ["heldout_scenarios.csv"] if evaluation is not None else ["heldout_conditions.csv"] if options.conditions else []
    written += [f"{INNER_DIR}/gains.json"] if (out / INNER_DIR / "gains.json").is_file() else []
    say(f"legjax.tune: wrote {out}/{', '.join(written)}, before_after.png, loss.png")
    say(f"legjax.tune: replay with: python -m legjax.simulate --scheme {options.scheme} --gains {out}/gains.json --plot tuned.png")
    return 0
