"""The receding-horizon MPC against SMC at equal torque and equal sensing (issue 27, item 2).

    python -m experiments.rhmpc_vs_smc [--out experiments/tuning/rhmpc_vs_smc] [--seeds 16]

Every row runs the paper scenario on the tuners' 16 held-out seeds (500–515; `legjax.run(...,
seed=s)`), with the whole-run and settled (t ≥ 10 s) ISE θ1, the regular-set ISE f, the peak and
RMS force error on the regular set, and the peak commanded torque (before the clip):

- smc as tuned without a torque limit under ideal force sensing (experiments/tuning/smc), then the
  same gains at ±200 N·m, then also under the 200 rad/s lowpass force sensor;
- smc tuned at ±200 N·m under the lowpass sensor (experiments/tuning/smc_saturated): the equal
  budget; and, as a second point of the same budget, the unlimited tuning's K_p and Δ with that
  run's K_f (the tuner's loss weighs the force as much as θ1 and chose another trade);
- rhmpc tuned (experiments/tuning/rhmpc; ±200 N·m are its QP's constraints, and it feeds no force
  back, so the force sensor does not enter), offset-free as well (`--offset-free`, k_d = 0.5), and
  its horizon H ∈ {10, 30, 50} intervals × moves
  N_u ∈ {3, 5} at the tuned weights, each with its compile time and its warm rollout time (median
  of five), and its 25-iteration QP solves against 400 iterations (the converged solve).

A second table adds a constant load of 20 N·m on each joint from t = 10 s (the scenario knobs
load=20, load_time=10 on the paper family), with the mean θ1 error over t ≥ 20 s: the steady
offset a controller without integral action or a disturbance estimate keeps.

OUT/table.md holds the tables docs/tuning.md quotes, OUT/results.json every number.
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

SMC = "experiments/tuning/smc/gains.json"
SMC_SATURATED = "experiments/tuning/smc_saturated/gains.json"
RHMPC = "experiments/tuning/rhmpc/gains.json"
SETTLE = 10.0
HORIZONS = (10, 30, 50)
MOVES = (3, 5)
CONVERGED_ITERATIONS = 400
LOAD = {"scenario": "paper", "knobs": {"load": 20.0, "load_time": 10.0}}
TAIL = 20.0  # s: the window of the steady offset under the load


def _summary(runs) -> dict:
    """Mean and max over the seeds of each figure (the diverged seeds counted, not averaged)."""
    import numpy as np

    rows = []
    for r in runs:
        m = r.metrics
        regular_time = r.config.T * (1.0 - m["masked_fraction"])
        rows.append({
            "ise_theta1": m["ise_theta1"], "ise_theta1_settled": m["ise_theta1_settled"], "ise_f": m["ise_f"],
            "peak_ef": m["peak_ef"], "rms_ef": float(np.sqrt(m["ise_f"] / regular_time)),
            "peak_tau": max(m["peak_tau1"], m["peak_tau2"]), "diverged": bool(m["diverged"]),
        })  # fmt: skip
    for row, r in zip(rows, runs):
        t = np.asarray(r.trajectory.t)
        error = np.asarray(r.trajectory.theta_ref)[:, 0] - np.asarray(r.trajectory.theta)[:, 0]
        row["tail_mean_e_theta1"] = abs(float(error[t >= TAIL].mean()))
    live = [row for row in rows if not row["diverged"]]
    out = {"n": len(rows), "diverged": len(rows) - len(live)}
    for name in ("ise_theta1", "ise_theta1_settled", "ise_f", "peak_ef", "rms_ef", "peak_tau", "tail_mean_e_theta1"):
        values = [row[name] for row in live]
        out[name] = {"mean": statistics.fmean(values), "max": max(values)} if values else None
    return out


def _runs(scheme, seeds, timed=True, **options):
    """(runs, compile s, warm s of one rollout: median of five; None untimed) for one configuration."""
    import jax

    import legjax
    from legjax.bench.suite import compile_time
    from legjax.profiling import median_time

    runs = [legjax.run(scheme, seed=s, t_settle=SETTLE, **options) for s in seeds]
    if not timed:
        return runs, None, None
    config, params = legjax.configure(scheme, **options)
    key = jax.random.PRNGKey(seeds[0])
    compiled, compile_s = compile_time(jax.jit(lambda p, k: legjax.rollout(config, p, k)), params, key)
    return runs, compile_s, median_time(lambda: compiled(params, key), 5)


def _row(label, scheme, seeds, timed=True, **options) -> dict:
    runs, compile_s, warm_s = _runs(scheme, seeds, timed, **options)
    shown = {k: v for k, v in options.items() if k != "gains" or isinstance(v, dict)}
    print(f"{label}: {shown}" + (f" compiled in {compile_s:.1f} s, one rollout {warm_s:.3f} s" if timed else ""), flush=True)
    return {"label": label, "scheme": scheme, "options": {k: str(v) for k, v in options.items()},
            "compile_s": compile_s, "rollout_s": warm_s, **_summary(runs), "_runs": runs}  # fmt: skip


def _cell(entry, name, spec=".4g") -> str:
    value = entry[name]
    return "—" if value is None else f"{value['mean']:{spec}} / {value['max']:{spec}}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.rhmpc_vs_smc")
    parser.add_argument("--out", default="experiments/tuning/rhmpc_vs_smc")
    parser.add_argument("--seeds", type=int, default=16)
    args = parser.parse_args(argv)
    for path in (SMC, SMC_SATURATED, RHMPC):
        if not Path(path).is_file():
            print(f"python -m experiments.rhmpc_vs_smc: error: {path} does not exist (run from the repository root)", file=sys.stderr)
            return 2
    from legjax._cli import start_jax
    from legjax.io import json_safe, load_gains_file, write_json, write_text

    start_jax(cache=False)  # the compile column is a cold compile, not a load from the cache
    import numpy as np

    seeds = list(range(500, 500 + args.seeds))
    t_start = time.perf_counter()
    rows = [
        _row("smc tuned unlimited, ideal sensing", "smc", seeds, gains=SMC),
        _row("smc tuned unlimited, at ±200 N·m, ideal sensing", "smc", seeds, gains=SMC, saturation=200.0),
        _row("smc tuned unlimited, at ±200 N·m, lowpass sensor", "smc", seeds, gains=SMC, saturation=200.0, force_sensor="lowpass"),
        _row("smc tuned at ±200 N·m and lowpass", "smc", seeds, gains=SMC_SATURATED, saturation=200.0, force_sensor="lowpass"),
        _row("smc: the unlimited tuning's K_p and Δ with the ±200/lowpass tuning's K_f, at ±200 N·m, lowpass", "smc", seeds,
             gains={**load_gains_file(SMC, "smc"), "Kf": load_gains_file(SMC_SATURATED, "smc")["Kf"]}, saturation=200.0,
             force_sensor="lowpass"),
        _row("rhmpc tuned (H = 10, N_u = 3)", "rhmpc", seeds, gains=RHMPC),
        _row("rhmpc tuned, offset-free (k_d = 0.5)", "rhmpc", seeds, gains=RHMPC, mpc_offset_free=True),
    ]
    mixed = {**load_gains_file(SMC, "smc"), "Kf": load_gains_file(SMC_SATURATED, "smc")["Kf"]}
    loaded = [
        _row("smc tuned at ±200 N·m and lowpass", "smc", seeds, False, gains=SMC_SATURATED, saturation=200.0, force_sensor="lowpass", **LOAD),
        _row("smc: the unlimited tuning's K_p, Δ with K_f = 6.91", "smc", seeds, False, gains=mixed, saturation=200.0, force_sensor="lowpass",
             **LOAD),
        _row("rhmpc tuned", "rhmpc", seeds, False, gains=RHMPC, **LOAD),
        _row("rhmpc tuned, offset-free (k_d = 0.5)", "rhmpc", seeds, False, gains=RHMPC, mpc_offset_free=True, **LOAD),
    ]
    sweep = [_row(f"rhmpc H = {h}, N_u = {n}", "rhmpc", seeds, gains=RHMPC, mpc_horizon=h, mpc_moves=n)
             for h in HORIZONS for n in MOVES]  # fmt: skip
    converged = _row(f"rhmpc tuned, {CONVERGED_ITERATIONS} QP iterations", "rhmpc", seeds, gains=RHMPC, qp_iterations=CONVERGED_ITERATIONS)
    base = rows[-2]["_runs"]
    dtheta = max(float(np.max(np.abs(np.asarray(a.trajectory.theta[:, 0]) - np.asarray(b.trajectory.theta[:, 0]))))
                 for a, b in zip(base, converged["_runs"]))  # fmt: skip
    dtau = max(float(np.max(np.abs(np.asarray(a.trajectory.tau_applied) - np.asarray(b.trajectory.tau_applied))))
               for a, b in zip(base, converged["_runs"]))  # fmt: skip
    wall = time.perf_counter() - t_start
    for entry in (*rows, *loaded, *sweep, converged):
        del entry["_runs"]
    result = {"seeds": seeds, "t_settle": SETTLE, "rows": rows, "under_a_load": loaded, "load": LOAD, "sweep": sweep, "converged": converged,
              "convergence": {"max_abs_dtheta1": dtheta, "max_abs_dtau_applied": dtau}, "wall_s": wall}  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "results.json", json_safe(result))
    head = ("| controller | diverged | ISE θ1 whole run | settled (t ≥ 10 s) | ISE f (regular set) | peak \\|e_f\\| (N) "
            "| RMS e_f (N) | peak commanded \\|τ\\| (N·m) |\n|---|---|---|---|---|---|---|---|")  # fmt: skip

    def line(e):
        return (f"| {e['label']} | {e['diverged']}/{e['n']} | {_cell(e, 'ise_theta1')} | {_cell(e, 'ise_theta1_settled')} "
                f"| {_cell(e, 'ise_f')} | {_cell(e, 'peak_ef')} | {_cell(e, 'rms_ef')} | {_cell(e, 'peak_tau', '.0f')} |")  # fmt: skip

    lines = [f"# rhmpc against SMC: the paper scenario, seeds {seeds[0]}–{seeds[-1]} (mean / max over the seeds that did not diverge)",
             "", f"Written by `python -m experiments.rhmpc_vs_smc` ({wall / 60:.1f} min on this machine).", "", head, *map(line, rows), "",
             f"## Under a constant load of 20 N·m on each joint from t = 10 s (mean θ1d − θ1 over t ≥ {TAIL:g} s: the steady offset)", "",
             "| controller | diverged | ISE θ1 whole run | settled (t ≥ 10 s) | ISE f (regular set) | \\|mean e_θ1\\|, t ≥ 20 s (rad) |",
             "|---|---|---|---|---|---|",
             *[f"| {e['label']} | {e['diverged']}/{e['n']} | {_cell(e, 'ise_theta1')} | {_cell(e, 'ise_theta1_settled')} "
               f"| {_cell(e, 'ise_f')} | {_cell(e, 'tail_mean_e_theta1')} |" for e in loaded], "",
             "## rhmpc's horizon and moves (the tuned weights; compile and one warm 30 s rollout in s)", "",
             "| H (intervals of 10 ms) | N_u | ISE θ1 whole run | settled | ISE f | peak commanded \\|τ\\| | compile s | rollout s |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for e, (h, n) in zip(sweep, [(h, n) for h in HORIZONS for n in MOVES]):
        lines.append(f"| {h} | {n} | {_cell(e, 'ise_theta1')} | {_cell(e, 'ise_theta1_settled')} | {_cell(e, 'ise_f')} "
                     f"| {_cell(e, 'peak_tau', '.0f')} | {e['compile_s']:.1f} | {e['rollout_s']:.3f} |")  # fmt: skip
    lines += ["", f"## The QP's 25 iterations against {CONVERGED_ITERATIONS} (the tuned weights, H = 10, N_u = 3)", "",
              head, line(rows[-2]), line(converged), "",
              f"Largest difference over the seeds: θ1 {dtheta:.3g} rad, applied torque {dtau:.3g} N·m.", ""]  # fmt: skip
    write_text(out / "table.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
