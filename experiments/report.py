"""docs/REPRODUCTION.md from the reproduction's results: the bottom line, the paper's every number
beside legjax's, and each claim's verdict with why.

Every number and every ordering in the text is computed here from the results (or from Table 2's
gains and the model's parameters), by the rule stated next to it, so the report changes with the
results and never says more than they do. Monte Carlo comparisons are paired: sample i of every
study draws the same disturbance (fold_in(PRNGKey(seed), i)). A run that diverges is measured over
[0, t_div) only (legjax.metrics): its frozen samples are not data.
"""

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from experiments.paper import (
    CLAIMS,
    DELAY_GRID,
    FIGURES,
    K_F_ZERO,
    LABELS,
    MARGIN_LABELS,
    PAPER_FORCE_PEAKS,
    PAPER_NUMBERS,
    PAPER_TORQUE_EVENT,
    RATE_MIN_FORCE,
    REACH_THETA1,
    S_MIN_GRID,
    STEP_AMPLITUDES,
    STUDIES,
    T_SETTLE,
    TUNED,
)  # fmt: skip
from legjax.config import Config
from legjax.io import atomic_path
from legjax.metrics import TRACKING_BAND, TRACKING_DWELL
from legjax.rollout import THETA1_LIMIT

HOLDS, CONTRADICTED, NOT_TESTABLE = "holds", "contradicted", "not testable"
FIG = "../experiments/reproduction/figures"
S_MIN = next(f.default for f in dataclasses.fields(Config) if f.name == "s_min")  # legjax's regular set (MODEL.md §3)


def g(x: float) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def dist(values: np.ndarray) -> str:
    """median [5 %, 95 %] of the finite values."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "n/a"
    lo, med, hi = np.percentile(v, [5, 50, 95])
    return f"{g(med)} [{g(lo)}, {g(hi)}]"


def _fig(number: int) -> str:
    slug = next(f.slug for f in FIGURES if f.number == number)
    return f"[Fig. {number}]({FIG}/fig{number:02d}_{slug}.png)"


def _table2():
    """Table 2's gains, as legjax holds them: the text's constants come from here."""
    from legjax.controllers.ladrc import table2_ladrc_smc
    from legjax.controllers.smc import table2_smc

    return table2_smc(), table2_ladrc_smc(2), table2_ladrc_smc(4)


def seeds_verdict(frac: float) -> str:
    """A paired Monte Carlo comparison: holds in ≥ 95 % of the seeds, contradicted in ≤ 5 %, else mixed."""
    return HOLDS if frac >= 0.95 else CONTRADICTED if frac <= 0.05 else f"mixed ({pct(frac)} of seeds)"


def error_rate(m: dict, suffix: str = "_settled") -> str:
    """The error rate |e_f|/|f| at the peak, where it is comparable with the paper's (|f_d| ≥ RATE_MIN_FORCE)."""
    f_ref = m[f"f_ref_at_peak_ef{suffix}"]
    if abs(f_ref) < RATE_MIN_FORCE:
        return f"not comparable (f_d = {g(f_ref)} N at the peak)"
    return f"{g(m[f'error_rate_ef{suffix}'])} %"


def nearest_crossing(t: float, crossings: list[float]) -> float:
    return float(min(crossings, key=lambda c: abs(c - t)))


def claim_c1(s: dict, mc: dict, meta: dict) -> dict:
    smc, mpc = mc["smc_uniform"], mc["mpc_uniform"]
    cells = {}
    for window, key in (("whole run", "ise_theta1"), (f"t ≥ {T_SETTLE:g} s", "ise_theta1_settled")):
        cells[window, "step"] = HOLDS if s["smc_step"][key] < s["mpc_step"][key] else CONTRADICTED
        cells[window, "uniform"] = seeds_verdict(float(np.mean(smc[key] < mpc[key])))
    sweep = []
    for a in STEP_AMPLITUDES:
        names = [f"{scheme}_step" if a == 1.0 else f"{scheme}_step_x{a:g}" for scheme in ("smc", "mpc")]
        sweep.append((a, s[names[0]], s[names[1]]))
    flips = {a: smc_["ise_theta1_settled"] < mpc_["ise_theta1_settled"] for a, smc_, mpc_ in sweep}
    settled = f"t ≥ {T_SETTLE:g} s"
    smc_gains = _table2()[0]
    L = np.array([1.0, -2.0])
    Kp = np.diag(np.asarray(smc_gains.Kp, dtype=np.float64))
    r1 = -(L @ np.ones(2)) / (L @ Kp @ L)
    delta = float(smc_gains.Delta)
    statement = (f"whole run: {cells['whole run', 'step']} under the step, {cells['whole run', 'uniform']} under the uniform; "
                 f"{settled}: {cells[settled, 'uniform']} under the uniform, {cells[settled, 'step']} under the unit step, "
                 f"and under a step of {', '.join(f'{a:g}' for a, ok in flips.items() if ok) or 'no'} N·m SMC is ahead after {T_SETTLE:g} s")  # fmt: skip
    why = (
        f"Over the whole {_setup_config().T:g} s the {_initial_error():g} rad initial error dominates the ISE: SMC's sliding surface (Δ = {delta:g} s⁻¹) lets it die out "
        f"slowly (|e_θ1| first below {REACH_THETA1:g} rad at {g(s['smc_uniform']['t_reach_theta1'])} s, uniform), where the MPC's is there at "
        f"{g(s['mpc_uniform']['t_reach_theta1'])} s. After t = {T_SETTLE:g} s SMC tracks the uniform case "
        f"better (median ISE ratio MPC/SMC {g(np.median(mpc['ise_theta1_settled'] / smc['ise_theta1_settled']))}). A constant "
        f"step d leaves SMC, which has no integral action, a steady offset (r1 → −Lᵀd/(LᵀK_pL) = {r1:.4g}·d, e1 → r1/Δ = "
        f"{r1 / delta:.3g} rad for d = 1 N·m; measured mean e_θ1 after {T_SETTLE:g} s: {g(s['smc_step']['mean_e_theta1_settled'])} rad), "
        f"so the step result scales with the step's amplitude, which the paper does not give (MODEL.md §5): the sweep below."
    )
    table = [
        f"| step amplitude (N·m per joint) | ISE θ1 SMC | ISE θ1 MPC | SMC, {settled} | MPC, {settled} | lower after {T_SETTLE:g} s |",
        "|---|---|---|---|---|---|",
    ]
    for a, smc_, mpc_ in sweep:
        table.append(f"| {a:g} | {g(smc_['ise_theta1'])} | {g(mpc_['ise_theta1'])} | {g(smc_['ise_theta1_settled'])} | "
                     f"{g(mpc_['ise_theta1_settled'])} | {'SMC' if flips[a] else 'MPC'} |")  # fmt: skip
    grid = [
        "| ISE θ1, SMC below MPC | step (seed 0, deterministic) | uniform (paired seeds) |",
        "|---|---|---|",
        *(f"| {w} | {cells[w, 'step']} | {cells[w, 'uniform']} |" for w in ("whole run", settled)),
    ]
    return {
        "verdict": statement,
        "seed": f"ISE θ1 SMC / MPC: step {g(s['smc_step']['ise_theta1'])} / {g(s['mpc_step']['ise_theta1'])}, "
        f"uniform {g(s['smc_uniform']['ise_theta1'])} / {g(s['mpc_uniform']['ise_theta1'])}; {settled}: step "
        f"{g(s['smc_step']['ise_theta1_settled'])} / {g(s['mpc_step']['ise_theta1_settled'])}, uniform "
        f"{g(s['smc_uniform']['ise_theta1_settled'])} / {g(s['mpc_uniform']['ise_theta1_settled'])}",
        "mc": f"uniform: SMC lower in {pct(np.mean(smc['ise_theta1'] < mpc['ise_theta1']))} of seeds ({settled}: "
        f"{pct(np.mean(smc['ise_theta1_settled'] < mpc['ise_theta1_settled']))}); ISE θ1 SMC {dist(smc['ise_theta1'])}, MPC {dist(mpc['ise_theta1'])}",
        "why": why,
        "tables": [grid, table],
        "rule": "each cell: SMC's ISE θ1 below MPC's (the step's one run; the uniform's paired seeds: holds in ≥ 95 %, contradicted in ≤ 5 %)",
        "figures": [_fig(6), _fig(7)],
    }


def _force_rows(s: dict, runs: tuple[str, ...]) -> list[str]:
    """Peak |e_f| of seed-0 runs: t ≥ T_SETTLE first, masked and unmasked side by side, the whole run
    second, and the settled peak under each s_min of S_MIN_GRID."""
    head = (f"| run | peak \\|e_f\\|, t ≥ {T_SETTLE:g} s (N) | at t (s) | unmasked | error rate | whole run | at t (s) | unmasked | "
            + " | ".join(f"t ≥ {T_SETTLE:g} s, s_min = {x:g}" for x in S_MIN_GRID) + " |")  # fmt: skip
    out = [head, "|" + "---|" * (8 + len(S_MIN_GRID))]
    for name in runs:
        m = s[name]
        out.append(f"| {LABELS.get(name, name)} | {g(m['peak_ef_settled'])} | {m['t_peak_ef_settled']:.2f} | {g(m['peak_ef_settled_unmasked'])} | "
                   f"{error_rate(m)} | {g(m['peak_ef'])} | {m['t_peak_ef']:.2f} | {g(m['peak_ef_unmasked'])} | "
                   + " | ".join(g(m[f"peak_ef_settled_s{x:g}"]) for x in S_MIN_GRID) + " |")  # fmt: skip
    return out


def _paper_peaks_near_crossings(claim: str, meta: dict) -> str:
    crossings = meta["singular_crossings"]
    parts = [f"{t:g} s (Fig. {fig}, {LABELS[run]}) is {abs(t - nearest_crossing(t, crossings)):.2f} s from the crossing at "
             f"{nearest_crossing(t, crossings):.2f} s" for c, fig, run, t in PAPER_FORCE_PEAKS if c == claim]  # fmt: skip
    return "The paper's peak at " + "; at ".join(parts) + " (θ1d crosses sin θ1 = 0, where the force is not observable, MODEL.md §3)"


def claim_c2(s: dict, mc: dict, meta: dict) -> dict:
    step, uni = s["smc_step"], s["smc_uniform"]
    ratios = mc["smc_uniform"]["peak_ef_settled"] / step["peak_ef_settled"]
    med, frac = float(np.median(ratios)), float(np.mean(ratios > 1))
    verdict = HOLDS if med >= 3 and frac >= 0.95 else CONTRADICTED
    kf_step, kf_uni = s["smc_step_kf0"], s["smc_uniform_kf0"]
    smc_gains = _table2()[0]
    one_plus = 1.0 + float(smc_gains.Kf)
    scale = (kf_step["peak_ef_settled"] / step["peak_ef_settled"], kf_uni["peak_ef_settled"] / uni["peak_ef_settled"])
    order = "step above uniform" if kf_step["peak_ef_settled"] > kf_uni["peak_ef_settled"] else "uniform above step"
    why = (
        f"legjax solves the force loop exactly (MODEL.md §2): the force error is the contact force that the disturbance and "
        f"the model terms alone would produce, divided by 1 + K_f = {one_plus:g}, whichever the disturbance. Measured: with "
        f"K_f = {K_F_ZERO:g} in place of {smc_gains.Kf:g} the settled peaks grow {g(scale[0])}× (step) and {g(scale[1])}× "
        f"(uniform), to {g(kf_step['peak_ef_settled'])} N and {g(kf_uni['peak_ef_settled'])} N: the paper's size, with "
        f"legjax's ordering ({order}). So the size of the paper's numbers would fit a force loop with a much weaker force "
        f"feedback, but not their ordering. {_paper_peaks_near_crossings('C2', meta)}; legjax's masked peaks are not there, "
        f"its unmasked ones are (the table)."
    )
    return {
        "verdict": verdict,
        "seed": f"peak |e_f| after {T_SETTLE:g} s: uniform {g(uni['peak_ef_settled'])} N vs step {g(step['peak_ef_settled'])} N "
        f"(whole run {g(uni['peak_ef'])} vs {g(step['peak_ef'])} N)",
        "mc": f"uniform peak |e_f| after {T_SETTLE:g} s {dist(mc['smc_uniform']['peak_ef_settled'])} N; larger than the (deterministic) "
        f"step's in {pct(frac)} of seeds, median ratio {g(med)}",
        "why": why,
        "tables": [_force_rows(s, ("smc_step", "smc_uniform", "smc_step_kf0", "smc_uniform_kf0"))],
        "rule": f"holds if the median uniform/step ratio of the peak |e_f| after {T_SETTLE:g} s is ≥ 3 and the uniform peak is the larger in ≥ 95 % of seeds",
        "figures": [_fig(8)],
    }


def claim_c3(s: dict, mc: dict, meta: dict) -> dict:
    smc, ladrc = mc["smc_uniform"], mc["ladrc_uniform"]
    frac_theta = float(np.mean(ladrc["ise_theta1"] < smc["ise_theta1"]))
    cut_settled = smc["peak_ef_settled"] / ladrc["peak_ef_settled"]
    cut = smc["peak_ef"] / ladrc["peak_ef"]
    theta = HOLDS if s["ladrc_uniform"]["ise_theta1"] < s["smc_uniform"]["ise_theta1"] and frac_theta >= 0.95 else CONTRADICTED
    force = HOLDS if np.median(cut_settled) > 10 and np.mean(cut_settled > 10) >= 0.95 else CONTRADICTED
    ladrc_gains = _table2()[1]
    sl = s["ladrc_uniform"]
    why = (
        f"θ1: the LESO-based outer loop brings θ1 onto the reference fast (|e_θ1| first below {REACH_THETA1:g} rad at "
        f"{g(sl['t_reach_theta1'])} s, SMC at {g(s['smc_uniform']['t_reach_theta1'])} s; ISE θ1 lower in {pct(frac_theta)} "
        f"of the seeds, median ratio SMC/LADRC-SMC {g(np.median(smc['ise_theta1'] / ladrc['ise_theta1']))}). Force: after "
        f"{T_SETTLE:g} s the two force errors are of the same size (median ratio SMC/LADRC-SMC {g(np.median(cut_settled))}, "
        f"above 10 in {pct(np.mean(cut_settled > 10))} of seeds): with an exact force loop the force error does not depend on how "
        f"θ1 is tracked (C2). Over the whole run LADRC-SMC's largest force error is its start-up ({g(sl['peak_ef'])} N at "
        f"t = {sl['t_peak_ef']:.2f} s, when ẑ(0) = {np.asarray(ladrc_gains.z0).tolist()} makes the first commands jump; median ratio "
        f"{g(np.median(cut))}). {_paper_peaks_near_crossings('C3', meta)}."
    )
    return {
        "verdict": f"θ1 {theta}; force {force}",
        "seed": f"ISE θ1 LADRC-SMC {g(sl['ise_theta1'])} vs SMC {g(s['smc_uniform']['ise_theta1'])}; peak |e_f| after {T_SETTLE:g} s "
        f"{g(sl['peak_ef_settled'])} vs {g(s['smc_uniform']['peak_ef_settled'])} N (whole run {g(sl['peak_ef'])} vs {g(s['smc_uniform']['peak_ef'])} N)",
        "mc": f"ISE θ1 lower in {pct(frac_theta)} of seeds; peak |e_f| SMC/LADRC-SMC after {T_SETTLE:g} s {dist(cut_settled)} (whole run {dist(cut)})",
        "why": why,
        "tables": [_force_rows(s, ("smc_uniform", "ladrc_uniform"))],
        "rule": f"θ1: LADRC-SMC's ISE θ1 lower on seed 0 and in ≥ 95 % of seeds; force: the peak |e_f| after {T_SETTLE:g} s more than 10× smaller (median, and in ≥ 95 % of seeds)",
        "figures": [_fig(9), _fig(10), _fig(11)],
    }


def claim_c4(s: dict, mc: dict, meta: dict) -> dict:
    one, many = s["ladrc4_uniform"], mc["ladrc4_uniform"]
    safe, unsafe = margin(mc["margin_ladrc4"])
    bracket = f"between {safe:g} and {unsafe:g} s" if safe is not None and unsafe is not None else "outside the swept grid"
    diverged = many["diverged"].astype(bool)
    rate_ = float(np.mean(diverged))
    t_div, onset = many["t_diverged"][diverged], many["t_onset"][diverged]
    onset = onset[onset >= 0]
    diverges = HOLDS if rate_ >= 0.95 else CONTRADICTED
    med_onset = float(np.median(onset)) if onset.size else None
    # "lags 2 s, diverges after about 10 s": a tracking phase that lasts to about 10 s (within 2.5 s).
    timing = HOLDS if med_onset is not None and abs(med_onset - 10.0) <= 2.5 else CONTRADICTED
    before_event = float(np.mean(diverged & (many["t_diverged"] < PAPER_TORQUE_EVENT)))
    past = float(np.mean(many["peak_tau_settled"] > 200.0))
    torque = NOT_TESTABLE if before_event >= 0.95 else seeds_verdict(past)
    why = (
        f"Without a predictor the 2 s delay destabilises the loop: {pct(rate_)} of the seeds diverge; the delay margin below "
        f"puts the limit {bracket}. The run does not track with a 2 s lag first: after the start-up brings θ1 within "
        f"{TRACKING_BAND:g} rad of θ1d for {TRACKING_DWELL:g} s, it leaves that band again at t_onset = {g(one['t_onset'])} s (seed 0; median {g(med_onset)} s over the "
        f"seeds), in an oscillation that grows until the divergence flag (|θ1| > {THETA1_LIMIT:g} rad, MODEL.md §7) at {g(one['t_diverged'])} s "
        f"(median {g(np.median(t_div)) if t_div.size else 'n/a'} s). The paper's ~10 s lies "
        + ("between the two" if med_onset is not None and t_div.size and med_onset < 10.0 < np.median(t_div) else "outside them")
        + f". Every metric of "
        f"these runs stops at t_div. The commanded torque stays within ±200 N·m from {T_SETTLE:g} s to the divergence in "
        f"{pct(1 - past)} of the seeds (seed 0: peak {g(one['peak_tau_settled'])} N·m); the paper's |τ2| > 200 N·m near "
        f"{PAPER_TORQUE_EVENT:g} s falls after legjax's divergence in {pct(before_event)} of the seeds, so it cannot be tested."
    )
    return {
        "verdict": f"divergence {diverges}; a 2 s lag with divergence after ~10 s {timing} (onset {g(med_onset)} s, flag "
        f"{g(np.median(t_div)) if t_div.size else 'n/a'} s); |τ2| > 200 N·m near {PAPER_TORQUE_EVENT:g} s {torque}",
        "seed": f"onset {g(one['t_onset'])} s, diverged at {g(one['t_diverged'])} s; ISE θ1 over [0, t_div) {g(one['ise_theta1'])}; "
        f"peak |τ| from {T_SETTLE:g} s to t_div {g(one['peak_tau_settled'])} N·m",
        "mc": f"diverged in {pct(rate_)} of seeds, at {dist(t_div)} s, onset {dist(onset)} s; peak |τ| after {T_SETTLE:g} s > 200 N·m in {pct(past)}",
        "why": why,
        "tables": [],
        "rule": "divergence holds if ≥ 95 % of seeds diverge; the timing if the median onset is within 2.5 s of 10 s; the torque "
        f"event is not testable if ≥ 95 % of seeds diverge before {PAPER_TORQUE_EVENT:g} s",
        "figures": [_fig(12), _fig(13), _fig(14)],
    }


MISMATCH = STUDIES["sp_model_mismatch"].mismatch


def _setup_config():
    import legjax

    return legjax.configure("sp")[0]


def _initial_error() -> float:
    """|θ1(0) − θ1d(0)|, the same for every run (legjax's x0 and the reference's offset)."""
    from legjax.reference import default_reference

    return abs(_x0()[0] - float(default_reference().offset))


def _x0():
    """Every run's initial joint state (legjax's default, MODEL.md §6)."""
    import legjax

    return [float(v) for v in np.asarray(legjax.configure("sp")[1].x0)]


def _mpc():
    """rhmpc's default Config (its horizon and interval)."""
    import legjax

    return legjax.configure("rhmpc")[0]


def _sensor_phase_deg(omega: float) -> float:
    """The phase lag of the sensor S(s) = c1/(c2 s² + c3 s + c4) at ω (degrees)."""
    from legjax.sensor import default_sensor

    _, c2, c3, c4 = (float(v) for v in np.asarray(default_sensor().c))
    return float(np.degrees(np.arctan2(c3 * omega, c4 - c2 * omega**2)))


def claim_c5(s: dict, mc: dict, meta: dict) -> dict:
    from legjax.reference import default_reference

    one, many, model = s["sp_uniform"], mc["sp_uniform"], mc["sp_model_mismatch"]
    rate_, rate_model = float(np.mean(many["diverged"])), float(np.mean(model["diverged"]))
    peak = np.maximum(many["peak_tau1"], many["peak_tau2"])
    within, within_settled = float(np.mean(peak <= 200.0)), float(np.mean(many["peak_tau_settled"] <= 200.0))
    stable = HOLDS if rate_ == 0.0 and rate_model == 0.0 and not one["diverged"] else CONTRADICTED
    ladrc_gains = _table2()[2]
    omega = float(default_reference().omega)
    why = (
        f"With the oracle predictor the Smith predictor's correction cancels the delayed measurement exactly, so the loop is the "
        f"undelayed one (an identity of Eq. 30, tests/test_claims.py): its stability says nothing about the delay. The evidence is "
        f"the realisable model predictor on a plant off by ±{pct(MISMATCH)}: {pct(rate_model)} of {model['diverged'].size} samples diverge "
        f"(Beyond the paper, below). After {T_SETTLE:g} s the commanded torque stays within ±200 N·m in {pct(within_settled)} of the "
        f"seeds (seed 0: {g(one['peak_tau_settled'])} N·m). In the start-up it does not: Table 2's ẑ(0) = "
        f"{np.asarray(ladrc_gains.z0).tolist()} starts the LESO's θ1 estimate at 0 against a measured {_x0()[0]:g} rad, the commanded torque "
        f"peaks at {g(max(one['peak_tau1'], one['peak_tau2']))} N·m and the saturation clips it for "
        f"{100 * one['saturated_fraction']:.2f} % of the run; θ1 swings over [{one['startup_theta1_min']:.2f}, "
        f"{one['startup_theta1_max']:.2f}] rad, outside 0 < θ1 ≤ π/2 for {one['startup_outside_s']:.2f} s of the first "
        f"{T_SETTLE:g} s. Stable is not tracking: after {T_SETTLE:g} s θ1 follows the sinusoid with {g(one['amplitude_theta1'])} of its "
        f"amplitude and a lag of {g(one['lag_theta1'])} s (least-squares fit at ω = {omega:g} rad/s; ISE θ1 after {T_SETTLE:g} s "
        f"{g(one['ise_theta1_settled'])} against {g(s['ladrc_uniform']['ise_theta1_settled'])} for the undelayed LADRC-SMC). Part of "
        f"the lag is structural: Eq. (30)'s predictor feeds the LESO the sensed angle S'(θ̂1), and S lags "
        f"{_sensor_phase_deg(omega):.0f}° at {omega:g} rad/s (docs/model.md, docs/tuning.md)."
    )
    return {
        "verdict": f"stability {stable}; |τ| ≤ 200 N·m {HOLDS if within_settled >= 0.95 else CONTRADICTED} after {T_SETTLE:g} s, "
        f"{HOLDS if within >= 0.95 else CONTRADICTED} over the whole run (the start-up)",
        "seed": f"not diverged; peak commanded |τ| {g(max(one['peak_tau1'], one['peak_tau2']))} N·m ({g(one['peak_tau_settled'])} after "
        f"{T_SETTLE:g} s); θ1 amplitude {g(one['amplitude_theta1'])}× θ1d's, lag {g(one['lag_theta1'])} s",
        "mc": f"diverged in {pct(rate_)} of seeds (model predictor, ±{pct(MISMATCH)} mismatch: {pct(rate_model)}); |τ| ≤ 200 N·m throughout in "
        f"{pct(within)}, after {T_SETTLE:g} s in {pct(within_settled)}",
        "why": why,
        "tables": [],
        "rule": "stability holds if no seed diverges, with the oracle and with the model predictor under mismatch; the torque "
        "bound if it holds in ≥ 95 % of seeds",
        "figures": [_fig(12), _fig(14)],
    }


def claim_c6(s: dict, mc: dict, meta: dict) -> dict:
    sp, ladrc4 = mc["sp_uniform"], mc["ladrc4_uniform"]
    cut = ladrc4["peak_ef"] / sp["peak_ef"]
    cut_settled = ladrc4["peak_ef_settled"] / sp["peak_ef_settled"]
    med, med_settled = float(np.median(cut)), float(np.median(cut_settled))
    settled = HOLDS if med_settled > 10 and np.mean(cut_settled > 10) >= 0.95 else CONTRADICTED
    whole = HOLDS if med > 10 and np.mean(cut > 10) >= 0.95 else CONTRADICTED
    one, no_sp = s["sp_uniform"], s["ladrc4_uniform"]
    paper_no_sp = next(t for c, _, run, t in PAPER_FORCE_PEAKS if c == "C6" and run == "ladrc4_uniform")
    why = (
        f"After {T_SETTLE:g} s, over the samples before the divergence, the median cut is {g(med_settled)}× (above 10 in "
        f"{pct(np.mean(cut_settled > 10))} of seeds); it compares a stable loop with one that is diverging, which says more about "
        f"C4 than about the force loop. Over the whole run both schemes' largest force error is the same start-up transient "
        f"({g(one['peak_ef'])} N at t = {one['t_peak_ef']:.2f} s with SP, {g(no_sp['peak_ef'])} N without): it comes before the "
        f"delay matters, so the median cut is {g(med)}×. The paper's peak without SP is at {paper_no_sp:g} s, "
        + (f"after legjax's divergence at {g(no_sp['t_diverged'])} s: not testable there." if no_sp["diverged"] and no_sp["t_diverged"] < paper_no_sp
           else "before legjax's run ends.")
    )  # fmt: skip
    return {
        "verdict": f"force cut > 10× {settled} after {T_SETTLE:g} s (median {g(med_settled)}×), {whole} over the whole run ({g(med)}×)",
        "seed": f"peak |e_f| after {T_SETTLE:g} s with SP {g(one['peak_ef_settled'])} N vs without {g(no_sp['peak_ef_settled'])} N "
        f"(whole run {g(one['peak_ef'])} vs {g(no_sp['peak_ef'])} N)",
        "mc": f"cut (no SP / SP) after {T_SETTLE:g} s {dist(cut_settled)}; whole run {dist(cut)}",
        "why": why,
        "tables": [_force_rows(s, ("ladrc4_uniform", "sp_uniform"))],
        "rule": "holds if the peak |e_f| cut is > 10× (median, and in ≥ 95 % of seeds), in each window",
        "figures": [_fig(15), _fig(16)],
    }


CLAIM_RULES = {"C1": claim_c1, "C2": claim_c2, "C3": claim_c3, "C4": claim_c4, "C5": claim_c5, "C6": claim_c6}


def verdicts(single: dict, studies: dict, meta: dict) -> dict[str, dict]:
    return {c: rule(single, studies, meta) for c, rule in CLAIM_RULES.items()}


_QUANTITY = {"ise_theta1": "ISE θ1 (rad²·s)", "ise_theta2": "ISE θ2 (rad²·s)", "ise_f": "ISE f (N²·s)", "peak_ef": "peak \\|e_f\\| (N)",
             "t_peak_ef": "time of the peak (s)", "error_rate_ef": "error rate at the peak (%)"}  # fmt: skip


def paper_table(s: dict, mc: dict) -> list[str]:
    """Every number the paper reports (Figs. 6-16) beside legjax's, same metric and window."""
    rows: dict[tuple[str, str], tuple[list[int], float]] = {}
    for figure in FIGURES:
        for metric, values in figure.paper.items():
            for run, value in zip(figure.runs, values):
                rows.setdefault((run, metric), ([], value))[0].append(figure.number)
    n = next(iter(mc.values()))["diverged"].shape[0] if mc else 0
    out = [
        f"| quantity | run | Fig. | window | the paper | legjax, seed 0 | unmasked | legjax, {n} seeds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (run, metric), (figs, value) in rows.items():
        m = s[run]
        whole = f"[0, {m['t_diverged']:.2f}) s, diverged" if m["diverged"] else "whole run"
        windows = [(f"t ≥ {T_SETTLE:g} s", "_settled"), (whole, "")] if not metric.startswith("ise") else [(whole, "")]
        for window, suffix in windows:
            key = f"{metric}{suffix}"
            if metric == "error_rate_ef":
                seed0 = error_rate(m, suffix)
                unmasked = error_rate(m, suffix + "_unmasked") if f"f_ref_at_peak_ef{suffix}_unmasked" in m else "—"
            else:
                fmt = (lambda v: f"{v:.2f}") if metric == "t_peak_ef" else g
                seed0 = fmt(m[key])
                unmasked = fmt(m[f"{key}_unmasked"]) if f"{key}_unmasked" in m else "—"
            if run not in mc:
                many = "— (deterministic)"
            elif metric == "error_rate_ef":  # over the seeds whose peak is where the rate is comparable
                comparable = np.abs(mc[run][f"f_ref_at_peak_ef{suffix}"]) >= RATE_MIN_FORCE
                many = f"{dist(mc[run][key][comparable])} % ({int(comparable.sum())} seeds comparable)" if comparable.any() else "not comparable"
            else:
                many = dist(mc[run][key])
            out.append(f"| {_QUANTITY[metric]} | {LABELS[run]} | {', '.join(map(str, figs))} | {window} | {value:.5g} | {seed0} | {unmasked} | {many} |")
    return out


def margin(m: dict) -> tuple[float | None, float | None]:
    """(largest grid delay below which no run diverged, first grid delay where one did)."""
    delays = np.unique(m["delay"])
    rates = np.array([np.mean(m["diverged"][m["delay"] == d]) for d in delays])
    if not np.any(rates > 0):
        return float(delays[-1]), None
    first = int(np.argmax(rates > 0))
    return (float(delays[first - 1]) if first else None), float(delays[first])


def _predictor_section(mc: dict) -> list[str]:
    rows = [("sp_uniform", "oracle, exact plant"), ("sp_oracle_mismatch", f"oracle, ±{pct(MISMATCH)} mismatch"),
            ("sp_model_mismatch", f"model, ±{pct(MISMATCH)} mismatch")]  # fmt: skip
    out = [
        "| predictor, true plant | diverged | ISE θ1 (rad²·s) | ISE θ1, t ≥ 10 s | ISE f (N²·s) | peak e_f, t ≥ 10 s (N) |",
        "|---|---|---|---|---|---|",
    ]
    for name, label in rows:
        m = mc[name]
        out.append(f"| {label} | {pct(np.mean(m['diverged']))} | {dist(m['ise_theta1'])} | {dist(m['ise_theta1_settled'])} | {dist(m['ise_f'])} | {dist(m['peak_ef_settled'])} |")
    oracle, model = mc["sp_oracle_mismatch"], mc["sp_model_mismatch"]
    ratio = model["ise_theta1_settled"] / oracle["ise_theta1_settled"]
    out += [
        "",
        f"Paired over the same seeds and the same perturbed plants, the model predictor's settled ISE θ1 over the oracle's has "
        f"median {g(np.median(ratio))} [{g(np.percentile(ratio, 5))}, {g(np.percentile(ratio, 95))}]; it is lower in "
        f"{pct(np.mean(ratio < 1))} of the samples. The oracle predicts from the true, undelayed θ1, so a wrong plant "
        f"model cannot hurt it; the model predictor runs a nominal copy of the inner loop, so the mismatch enters its "
        "prediction. " + ("Both keep every sample stable." if not (oracle["diverged"].any() or model["diverged"].any())
                          else f"Diverged: oracle {pct(np.mean(oracle['diverged']))}, model {pct(np.mean(model['diverged']))}."),
    ]
    return out


def _margin_section(mc: dict) -> list[str]:
    out = [
        "| scheme | largest delay with no divergence (s) | first delay with ≥ 50 % diverged (s) | median ISE θ1 at 0 s | at 2 s |",
        "|---|---|---|---|---|",
    ]
    for name, label in MARGIN_LABELS.items():
        m = mc[name]
        delays = np.unique(m["delay"])
        rates = np.array([np.mean(m["diverged"][m["delay"] == d]) for d in delays])
        safe, unsafe = margin(m)
        text = "none (diverges at 0 s)" if safe is None else f"{safe:g}" if unsafe is not None else f"≥ {safe:g} (the whole grid)"
        half = delays[rates >= 0.5]
        first_half = f"{half[0]:g}" if half.size else f"none up to {delays[-1]:g}"

        def med(d):
            at = (m["delay"] == d) & ~m["diverged"].astype(bool)
            return g(np.median(m["ise_theta1"][at])) if at.any() else "all diverged"

        out.append(f"| {label} | {text} | {first_half} | {med(0.0)} | {med(2.0)} |")
    n = int(mc["margin_ladrc"]["index"].max()) + 1
    out += [
        "",
        f"Sensor delay D^s on the grid {', '.join(f'{d:g}' for d in DELAY_GRID[:6])}, 0.25, 0.5, …, 3 s, {n} seeds per delay, the predictor's D'^s = D^s. MPC and SMC have no "
        f"entry: they feed back the undelayed joint state (MODEL.md §5), so the sensor delay is not in their loop. "
        f"![delay margin](../experiments/reproduction/montecarlo/delay_margin.png)",
    ]
    return out


def _fair_mpc_section(single: dict, mc: dict) -> list[str]:
    """C1 asked of a receding-horizon MPC (docs/model.md, 'rhmpc'), hand-set and tuned."""
    rows = [("SMC", "Table 2", "smc", "smc_uniform"), ("SMC", "tuned", None, "tuned_smc"),
            ("MPC of Eqs. 13-17", "Table 2", "mpc", "mpc_uniform"),
            ("receding-horizon MPC", "hand-set", "rhmpc", "rhmpc_uniform"), ("receding-horizon MPC", "tuned", None, "tuned_rhmpc")]  # fmt: skip
    out = [
        "| controller | gains | ISE θ1, step, seed 0 | t ≥ 10 s | ISE θ1, uniform (MC) | t ≥ 10 s | ISE f (MC) | peak e_f (MC, N) | peak \\|τ\\| (MC, N·m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, label, run, study in rows:
        m = mc[study]
        step = (g(single[f"{run}_step"]["ise_theta1"]), g(single[f"{run}_step"]["ise_theta1_settled"])) if run else ("—", "—")
        tau = np.maximum(m["peak_tau1"], m["peak_tau2"])
        out.append(f"| {name} | {label} | {step[0]} | {step[1]} | {dist(m['ise_theta1'])} | {dist(m['ise_theta1_settled'])} | "
                   f"{dist(m['ise_f'])} | {dist(m['peak_ef'])} | {dist(tau)} |")  # fmt: skip
    pairs = (("smc_uniform", "rhmpc_uniform", "SMC (Table 2) against the hand-set receding-horizon MPC"),
             ("tuned_smc", "tuned_rhmpc", "tuned SMC against tuned receding-horizon MPC"))  # fmt: skip
    said = []
    for a, b, what in pairs:
        frac = float(np.mean(mc[a]["ise_theta1"] < mc[b]["ise_theta1"]))
        frac_settled = float(np.mean(mc[a]["ise_theta1_settled"] < mc[b]["ise_theta1_settled"]))
        said.append(f"{what}: SMC has the lower ISE θ1 in {pct(frac)} of the seeds ({pct(frac_settled)} after t = {T_SETTLE:g} s)")
    ratio = float(np.median(mc["tuned_rhmpc"]["ise_theta1"] / mc["tuned_smc"]["ise_theta1"]))
    tau = {k: float(np.median(np.maximum(mc[k]["peak_tau1"], mc[k]["peak_tau2"]))) for k in ("tuned_smc", "tuned_rhmpc")}
    out += ["", "; ".join(said) + f" (median ratio of the tuned ISEs rhmpc/SMC {g(ratio)}). The budgets differ: the tuned "
            f"SMC commands up to {g(tau['tuned_smc'])} N·m (smc runs without saturation and its tuning only penalises the excess), "
            f"the tuned receding-horizon MPC {g(tau['tuned_rhmpc'])} N·m, its QP's bound. The receding-horizon MPC feeds back no "
            "force, so a disturbance's effect on f is not corrected, where SMC's K_f divides it by 1 + K_f: its median ISE f is "
            f"{g(np.median(mc['tuned_rhmpc']['ise_f']) / np.median(mc['tuned_smc']['ise_f']))}× the tuned SMC's."]  # fmt: skip
    return out


def _tuned_section(mc: dict) -> list[str]:
    names = {"smc": "smc_uniform", "ladrc": "ladrc_uniform", "ladrc4": "ladrc4_uniform", "sp": "sp_uniform", "rhmpc": "rhmpc_uniform"}
    out = [
        "| scheme | gains | diverged | ISE θ1 (rad²·s) | ISE θ1, t ≥ 10 s | ISE f (N²·s) | peak e_f (N) | tuned better on ISE θ1 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for scheme, base_name in names.items():
        base, tuned = mc[base_name], mc[f"tuned_{scheme}"]
        better = pct(np.mean(tuned["ise_theta1"] < base["ise_theta1"]))
        for label, m, b in (("Table 2" if scheme != "rhmpc" else "hand-set", base, ""), ("tuned", tuned, better)):
            out.append(f"| {scheme} | {label} | {pct(np.mean(m['diverged']))} | {dist(m['ise_theta1'])} | {dist(m['ise_theta1_settled'])} | {dist(m['ise_f'])} | {dist(m['peak_ef'])} | {b} |")
    out += ["", "Tuned gains: " + ", ".join(f"[{s}]({'../' + p})" for s, p in TUNED.items()) + " (made by `bash tuning/run_experiments.sh`, docs/tuning.md); the tuning trained on seeds 0-3 (0-7 for sp) of its own key stream, not on these."]
    return out


ABLATION = Path(__file__).resolve().parent / "tuning" / "sp_realistic" / "feedback_ablation.json"


def _architecture_section() -> list[str]:
    """What the feedback ablation (tuning/feedback_ablation.py) says about the paper's architecture:
    the delayed outer loop on and cut, and the inner SMC alone, in MODEL.md §9's realistic scenarios."""
    if not ABLATION.is_file():
        return ["(No feedback ablation committed: `python tuning/feedback_ablation.py ...`, docs/tuning.md.)"]
    data = json.loads(ABLATION.read_text())
    rows = {(r["scenarios"], r["controller"]): r for r in data["rows"]}
    arms = list(dict.fromkeys(r["scenarios"] for r in data["rows"]))
    controllers = list(dict.fromkeys(r["controller"] for r in data["rows"]))
    out = ["| held-out scenarios | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    for arm in arms:
        cells = []
        for c in controllers:
            r = rows[(arm, c)]
            st = r["ise_theta1_settled"]
            cells.append(f"{g(st['p50'])} [{g(st['p95'])}], {r['diverged']}/{r['n']} diverged")
        out.append(f"| {arm} | " + " | ".join(cells) + " |")
    on, cut = rows[("as drawn", "sp, feedback on")], rows[("as drawn", "sp, feedback cut")]
    smc = rows.get(("as drawn", "smc alone"))

    def cut_ratio(arm):  # cut / on, settled p50
        return rows[(arm, "sp, feedback cut")]["ise_theta1_settled"]["p50"] / rows[(arm, "sp, feedback on")]["ise_theta1_settled"]["p50"]

    ratio = cut_ratio("as drawn")
    ratios = {arm: cut_ratio(arm) for arm in arms}
    knob_arms = [arm for arm in ("encoder bias 0", "load 0") if arm in ratios]
    # The knob whose removal shrinks what the feedback is worth the most is what it is there for.
    main_arm = min(knob_arms, key=lambda arm: ratios[arm]) if knob_arms else None
    main_knob = {"encoder bias 0": "encoder bias", "load 0": "load step"}.get(main_arm)
    text = [
        "",
        f"Settled ISE θ1 (t ≥ 10 s, rad²·s), median [95th percentile] over {data['n']} held-out realistic scenarios, for the "
        f"tuned sp of `{data['gains']}` with its delayed outer feedback on and cut (the LESO sees the predictor's ŷ alone), "
        "and tuned smc alone; each row fixes the named knobs at 0. Made by `python tuning/feedback_ablation.py` (docs/tuning.md).",
        "",
        "- Cut, the median is " + ", ".join(f"{ratios[arm]:.2f}× worse {('as drawn' if arm == 'as drawn' else 'with the ' + arm)}"
                                              for arm in arms) + "."
        + (f" Removing the {main_knob} shrinks what the delayed feedback is worth the most: in this architecture the slow, delayed "
           "outer loop is there for what the inner SMC cannot see or reject, a bias of its encoders (≤ 0.02 rad) and a load step (no "
           "integral action on θ1, rejected only in proportion to its stiffness)." if main_knob else ""),
    ]
    if smc is not None:
        s_on, s_cut, s_smc = (r["ise_theta1_settled"]["p50"] for r in (on, cut, smc))
        if s_smc <= s_on or s_cut > s_smc:
            text.append(f"- The inner SMC alone, which sees the undelayed (biased) joint state and the reference's derivatives, reaches "
                        f"{g(s_smc)}, against the tuned sp's {g(s_on)} and {g(s_cut)} cut: as tuned, the LADRC's command, which becomes "
                        "the SMC's position reference, costs more than the outer loop's correction wins. The paper's claim that the SP is "
                        "what makes the delayed loop usable holds against the cut loop at best, not against the inner loop without an "
                        "outer one.")
        else:
            share = (s_smc - s_cut) / (s_smc - s_on)
            text.append(f"- The tuned sp reaches {g(s_on)}, 1/{s_smc / s_on:.1f} of the inner SMC alone's {g(s_smc)} (tuned on the same "
                        f"scenarios and loss). With its outer feedback cut it still reaches {g(s_cut)}: {share:.0%} of the gap to smc "
                        "alone is the cascade without the delayed measurement (its inner loop and the LADRC's command), the rest the "
                        "delayed feedback through the Smith predictor. "
                        + (f"The paper's claim that the SP makes the delayed loop usable holds: with it the median is {ratio:.2f}× "
                           f"better than cut and {s_smc / s_on:.1f}× better than the inner loop without an outer one."
                           if ratio > 1.0 else f"The delayed feedback does not pay here: cut, the median is {ratio:.2f}× the tuned one."))
    return out + text


def bottom_line(v: dict, s: dict, mc: dict, meta: dict) -> list[str]:
    """About five lines, every number computed."""
    smc_gains = _table2()[0]
    force_runs = sorted({run for f in FIGURES if "peak_ef" in f.paper for run in f.runs})
    paper_peaks = [value for f in FIGURES for value in f.paper.get("peak_ef", ())]
    ours = [s[run]["peak_ef_settled"] for run in force_runs]
    kf0 = [s["smc_step_kf0"]["peak_ef_settled"], s["smc_uniform_kf0"]["peak_ef_settled"]]
    # The ISEs the paper reports for SMC and the LADRC schemes (its MPC's are of legjax's size).
    paper_ise = [v for f in FIGURES for key, values in f.paper.items() if key.startswith("ise")
                 for run, v in zip(f.runs, values) if not run.startswith("mpc")]  # fmt: skip
    distance = max(abs(t - nearest_crossing(t, meta["singular_crossings"])) for c, _, _, t in PAPER_FORCE_PEAKS if c in ("C2", "C3"))
    theta2_ratio = s["smc_uniform"]["ise_theta2"] / s["smc_uniform"]["ise_theta1"]
    return [
        f"- **Position (θ1).** C1: {v['C1']['verdict']}. C3: {v['C3']['verdict'].split(';')[0]}. C4: {v['C4']['verdict']}. "
        f"C5: {v['C5']['verdict']}.",
        f"- **Force.** C2 {v['C2']['verdict']}; C3 {v['C3']['verdict'].split(';')[1].strip()}; C6: {v['C6']['verdict']}. "
        f"legjax solves the force loop exactly, which divides every disturbance's force error by 1 + K_f = {1 + float(smc_gains.Kf):g}: "
        f"its peaks after {T_SETTLE:g} s are {g(min(ours))}-{g(max(ours))} N where the paper's are {g(min(paper_peaks))}-"
        f"{g(max(paper_peaks))} N; with K_f → 0 SMC's are {g(min(kf0))}-{g(max(kf0))} N, the paper's size.",
        f"- **Windows.** The paper's force peaks all come after the start-up, so the peaks after t = {T_SETTLE:g} s are the main "
        f"comparison; those of C2 and C3 sit within {distance:.2f} s of a crossing of sin θ1d = 0, where legjax masks the force "
        f"(|sin θ1| < {S_MIN:g}) and shows the unmasked value beside. A run that diverges is measured up to its divergence only.",
        f"- **Absolute values.** The paper's ISEs of SMC and the LADRC schemes ({g(min(paper_ise))} to {g(max(paper_ise))}) are out of reach of any run that starts "
        f"{_initial_error():g} rad off its reference, and on the constraint ISE θ2 = {theta2_ratio:.3g}·ISE θ1 (MODEL.md §7) where the paper has them "
        "about equal: legjax compares orderings and ratios.",
    ]


def _setup() -> str:
    import legjax

    config, params = legjax.configure("sp")
    d = params.disturbance
    # the paper's rates: |f| = peak |e_f| / rate at its peaks
    paper_f = [100 * p / r for f in FIGURES if "error_rate_ef" in f.paper for p, r in zip(f.paper["peak_ef"], f.paper["error_rate_ef"])]
    return (
        f"**Setup.** Table 2's gains and legjax's defaults (docs/model.md): dt = {config.dt * 1e3:g} ms, T = {config.T:g} s, the "
        f"uniform disturbance U(−{float(d.amplitude[0]):g}, {float(d.amplitude[0]):g}) N·m per joint held {float(d.hold_time):g} s, "
        f"the step [{float(d.amplitude[0]):g}, {float(d.amplitude[1]):g}] N·m from {float(d.step_time):g} s; for the delay group the "
        f"sensor S(s) with c = {np.asarray(params.sensor.c).tolist()}, a {float(params.sensor_delay):g} s sensor delay and "
        f"±{float(params.torque_limit):g} N·m saturation. *Seed 0* is one run with `PRNGKey(0)`; the Monte Carlo columns are paired "
        "seeds (sample i uses `fold_in(PRNGKey(seed), i)`), the same draws for every scheme. The step disturbance is deterministic: "
        f"its one run is its whole distribution. Force metrics are taken on the regular set |sin θ1| ≥ {S_MIN:g} (MODEL.md §3), "
        f"with the unmasked value beside; *t ≥ {T_SETTLE:g} s* marks metrics after the start-up transient (every run starts {_initial_error():g} rad "
        "off its reference). Error rates |e_f|/|f| at the peak are compared only where |f_d| ≥ "
        f"{RATE_MIN_FORCE:g} N there (the paper's sit at |f| = {g(min(paper_f))}-{g(max(paper_f))} N). A run that diverges (|θ1| > {THETA1_LIMIT:g} rad) is frozen by the "
        "simulator; every metric, band and curve of it ends at t_div."
    )


def _cell(text: str) -> str:
    """Text for a markdown table cell: its own bars escaped."""
    return text.replace("|", "\\|")


def _commit(commit: str | None) -> str:
    """The short hash, with legjax.io.git_commit's "-dirty" when the tree had uncommitted changes."""
    if not commit:
        return "unknown"
    return commit[:10] + ("-dirty" if commit.endswith("-dirty") else "")


def render(single: dict, studies: dict, meta: dict) -> str:
    v = verdicts(single, studies, meta)
    n = meta["n"]
    lines = [
        "# Reproducing the paper, claim by claim",
        "",
        f"Generated by `{meta['command']}` on {meta['created']} (commit {_commit(meta.get('git_commit'))}, "
        f"{len(meta['devices'])} {meta['devices'][0].split(':')[0].split('_')[0].lower()} device(s); the Monte Carlo part "
        f"ran {sum(x['rollouts'] for x in meta['studies'].values())} rollouts in {sum(x['seconds'] for x in meta['studies'].values()) / 60:.1f} min). "
        "Do not edit by hand: the text and the verdicts come from `experiments/report.py`, the numbers from the run.",
        "",
        "## Bottom line",
        "",
        *bottom_line(v, single, studies, meta),
        "",
        "## The paper's numbers beside legjax's",
        "",
        f"Seed 0 and the median [5 %, 95 %] over {n} seeds; the same metric and window as the paper's, the peaks after "
        f"t = {T_SETTLE:g} s first (where the paper's all fall) and over the whole run second.",
        "",
        *paper_table(single, studies),
        "",
        "## Verdicts",
        "",
        "| claim | verdict |",
        "|---|---|",
        *(f"| **{c}** {_cell(CLAIMS[c])} | {_cell(r['verdict'])} |" for c, r in v.items()),
        "",
        _setup(),
    ]
    for c, r in v.items():
        lines += [
            "",
            f"## {c}: {CLAIMS[c]}",
            "",
            f"- The paper: {PAPER_NUMBERS[c]}.",
            f"- legjax, seed 0: {r['seed']}.",
            f"- legjax, {n} seeds: {r['mc']}.",
            f"- **Verdict: {r['verdict']}.** {r['why']}",
            f"- Rule: {r['rule']}.",
            f"- Figures: {', '.join(r['figures'])}.",
        ]
        for table in r["tables"]:
            lines += ["", *table]
    lines += [
        "",
        "## Beyond the paper",
        "",
        f"### The oracle against the model Smith predictor, ±{pct(MISMATCH)} plant mismatch ({n} seeds)",
        "",
        f"Each p_i of the true plant is scaled by an independent U({1 - MISMATCH:g}, {1 + MISMATCH:g}) factor; the controllers and the model "
        "predictor keep the nominal p. Median [5 %, 95 %] over the seeds:",
        "",
        *_predictor_section(studies),
        "",
        f"### C1 against a receding-horizon MPC (uniform disturbance, {n} seeds)",
        "",
        "The paper's MPC (Eqs. 13-17) has no horizon and no constraints, so C1 says nothing about model predictive "
        f"control as the field knows it. `rhmpc` is that controller: a QP every {1e3 * _mpc().mpc_interval:g} ms over a "
        f"{_mpc().mpc_horizon * _mpc().mpc_interval:g} s horizon, torques "
        "within ±200 N·m (docs/model.md). Median [5 %, 95 %] over the seeds; the step rows are the one deterministic run.",
        "",
        *_fair_mpc_section(single, studies),
        "",
        "### The delay margin of each scheme",
        "",
        *_margin_section(studies),
        "",
        f"### Tuned gains against Table 2 (uniform disturbance, {n} seeds)",
        "",
        *_tuned_section(studies),
        "",
        "### The delayed outer loop in realistic scenarios (MODEL.md §9): what the ablation says",
        "",
        *_architecture_section(),
        "",
        "## Regenerate",
        "",
        "```",
        "pip install -e '.[test]'",
        "python -m experiments.reproduce            # every figure, the studies and this file",
        "python -m experiments.reproduce --skip-mc  # figures and report from the saved studies",
        "```",
        "",
        "The results land in `experiments/reproduction/`: `figures/` (Figs. 6-16 as PNG and PDF), `single_seed.json`, "
        "`montecarlo/<study>.npz` (every rollout's metrics, key and true plant), `montecarlo/bands.npz` (the 5-95 % bands of "
        "the figures), `montecarlo/delay_margin.png`, and `reproduction.json` (command, versions, devices, run time, the "
        "reference's singular crossings). `tests/test_claims.py` asserts the model facts behind the verdicts and reruns four "
        "of the committed Monte Carlo samples.",
        "",
    ]
    return "\n".join(lines)


def write_report(path: str | os.PathLike, single: dict, studies: dict, meta: dict) -> None:
    text = render(single, studies, meta)
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(text)
