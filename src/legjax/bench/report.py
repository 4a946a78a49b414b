"""The bench table and its targets (issues 5 and 10), from the raw figures of `suite`."""

import math

from legjax.bench.suite import Setup
from legjax.gains import LADRC_SCHEMES

NA = None  # a peer that does not run this figure


def _row(figure: str, unit: str, legjax, numpy=NA, solve_ivp=NA, numba=NA, note: str = "") -> dict:
    return {"figure": figure, "unit": unit, "legjax": legjax, "numpy": numpy, "solve_ivp": solve_ivp, "numba": numba, "note": note}


def table(f: dict, setup: Setup) -> tuple[list[dict], list[dict]]:
    T = f"{setup.T:g} s"
    has_numba = "numba_rollout_s" in f
    scaled = f"NumPy and solve_ivp timed over {f['peer_T']:g} s and scaled to {T}" if f["peer_T"] != setup.T else ""
    ms = 1e3
    rows = [
        _row(f"one smc rollout, {T}, θ1 out", "ms", f["smc_rollout_theta1_s"] * ms, f["numpy_rollout_s"] * ms, f.get("solve_ivp_rollout_s", math.nan) * ms,
             f["numba_rollout_s"] * ms if has_numba else NA, "; ".join(x for x in ("every column returns θ1(t) only", scaled) if x)),
        _row(f"one smc rollout, {T}, full Trajectory", "ms", f["smc_rollout_s"] * ms, note="legjax.rollout: every field of Trajectory"),
        _row(f"one sp rollout, {T}", "ms", f["sp_rollout_s"] * ms),
        _row(f"one rhmpc rollout, {T}", "ms", f["rhmpc_rollout_s"] * ms,
             note=f"{f['rhmpc_qps']} QPs (BoxOSQP, 25 warm-started iterations each), {f['rhmpc_rollout_s'] / f['smc_rollout_s']:.1f}× smc"),
        _row(f"{f['smc_batch']} smc rollouts", "M steps/s", f["smc_batch_steps_per_s"] / 1e6,
             f["numpy_batch_steps_per_s"] / 1e6, f.get("solve_ivp_batch_steps_per_s", math.nan) / 1e6,
             f["numba_batch_steps_per_s"] / 1e6 if has_numba else NA,
             f"all on {f['cores']} cores: legjax sharded vmap, chunks of {f['smc_batch_chunk']}; Numba prange; "
             f"NumPy, solve_ivp: one core's rate × {f['cores']} (perfect scaling)"),
        _row(f"{f['sp_batch']} sp rollouts", "M steps/s", f["sp_batch_steps_per_s"] / 1e6, note=f"sharded vmap, chunks of {f['sp_batch_chunk']}"),
    ]  # fmt: skip
    for T_grad in f["grad_T"]:
        loss = f[f"grad_loss_T{T_grad:g}_s"]
        for mode in ("reverse", "forward"):
            if f"grad_{mode}_T{T_grad:g}_s" not in f:
                continue
            s = f[f"grad_{mode}_T{T_grad:g}_s"]
            adjoint = ", JAX's transpose of the delay lines" if mode == "reverse" and f["grad_scheme"] in LADRC_SCHEMES else ""
            rows.append(_row(f"{f['grad_scheme']} loss gradient, {mode} mode{adjoint}, T = {T_grad:g} s", "s", s, note=f"{s / loss:.2f}× the loss ({loss:.3g} s); {f[f'grad_{mode}_T{T_grad:g}_temp_mb']:.2g} MB XLA temp"))
    default_targets = []
    if "default_grad_T" in f:  # the tuner's own problem (issue 25): its default set, both modes
        d = f["default_grad_scheme"]
        what = f"{f['default_grad_params']} leaves, {f['default_grad_batch']} {f['default_grad_scenario']} scenarios"
        for T_grad in f["default_grad_T"]:
            loss = f[f"default_grad_loss_T{T_grad:g}_s"]
            for mode in ("forward", "reverse"):
                s = f[f"default_grad_{mode}_T{T_grad:g}_s"]
                default = " (the tuner's default)" if mode == f["default_grad_mode"] else ""
                adjoint = ", the delay lines' history adjoint" if mode == "reverse" and d in LADRC_SCHEMES else ""  # Objective.delay_adjoint
                rows.append(_row(f"{d} tuner's own gradient, {mode} mode{adjoint}{default}, T = {T_grad:g} s", "s", s,
                                 note=f"{what}; {s / loss:.2f}× its loss ({loss:.3g} s); {f[f'default_grad_{mode}_T{T_grad:g}_temp_mb']:.2g} MB XLA temp; "
                                      f"compile {f[f'default_grad_{mode}_T{T_grad:g}_compile_s']:.1f} s"))  # fmt: skip
        T_lo, T_hi, mode = f["default_grad_T"][0], f["default_grad_T"][-1], f["default_grad_mode"]
        default_targets = [
            {"target": f"{d} tuner's own gradient ({mode} mode, {what}) ≤ 3× its loss, T = {T_hi:g} s (issue 25)",
             "value": f[f"default_grad_{mode}_T{T_hi:g}_s"] / f[f"default_grad_loss_T{T_hi:g}_s"], "limit": 3.0, "better": "lower"},
            {"target": f"its memory from T = {T_lo:g} to {T_hi:g} s grows less than 3×",
             "value": f[f"default_grad_{mode}_T{T_hi:g}_temp_mb"] / f[f"default_grad_{mode}_T{T_lo:g}_temp_mb"], "limit": 3.0, "better": "lower"},
        ]  # fmt: skip
    schemes = {k.removeprefix("compile_").removesuffix("_s"): v for k, v in f.items() if k.startswith("compile_")}
    slowest = max(schemes, key=schemes.get)
    rows.append(_row("compile one rollout, slowest scheme", "s", schemes[slowest], numba=f.get("numba_compile_s", NA) if has_numba else NA,
                     note=f"{slowest}; " + ", ".join(f"{k} {v:.1f}" for k, v in schemes.items())))
    batch = {k: v for k, v in f.items() if k.endswith("_batch_compile_s") and not k.startswith("numba")}
    rows.append(_row("compile a sharded batch, slowest", "s", max(batch.values()), numba=f.get("numba_batch_compile_s", NA) if has_numba else NA, note=max(batch, key=batch.get).removesuffix("_batch_compile_s")))
    grads = {k: v for k, v in f.items() if k.startswith(("grad_", "default_grad_")) and k.endswith("_compile_s")}
    rows.append(_row("compile a loss gradient, slowest", "s", max(grads.values()), note=max(grads, key=grads.get).removesuffix("_compile_s")))

    T_lo, T_hi = f["grad_T"][0], f["grad_T"][-1]
    mode = f["grad_default_mode"]
    mem_lo, mem_hi = f[f"grad_{mode}_T{T_lo:g}_temp_mb"], f[f"grad_{mode}_T{T_hi:g}_temp_mb"]
    targets = [
        {"target": "one smc rollout (θ1 out, as the Numba loop) ≤ 1.5× the Numba loop's time", "value": f["smc_rollout_theta1_s"] / f["numba_rollout_s"] if has_numba else None, "limit": 1.5, "better": "lower"},
        {"target": f"{f['smc_batch']} smc rollouts ≥ 2× the Numba prange steps/s on the same cores", "value": f["smc_batch_steps_per_s"] / f["numba_batch_steps_per_s"] if has_numba else None, "limit": 2.0, "better": "higher"},
        {"target": "one sp rollout ≤ 2× one smc rollout", "value": f["sp_rollout_s"] / f["smc_rollout_s"], "limit": 2.0, "better": "lower"},
        {"target": "one rhmpc rollout ≤ 20× one smc rollout", "value": f["rhmpc_rollout_s"] / f["smc_rollout_s"], "limit": 20.0, "better": "lower"},
        {"target": f"{f['grad_scheme']} loss gradient ({mode} mode, {f['grad_params']} gains, {f['grad_batch']} seeds: issue 10's set) ≤ 4× the loss, T = {T_hi:g} s",
         "value": f[f"grad_{mode}_T{T_hi:g}_s"] / f[f"grad_loss_T{T_hi:g}_s"], "limit": 4.0, "better": "lower"},
        {"target": f"its memory from T = {T_lo:g} to {T_hi:g} s grows less than 3×", "value": mem_hi / mem_lo, "limit": 3.0, "better": "lower"},
        {"target": "compile time of any scheme's rollout < 10 s", "value": schemes[slowest], "limit": 10.0, "better": "lower"},
        *default_targets,
    ]  # fmt: skip
    for t in targets:
        v = t["value"]
        t["met"] = None if v is None else (v <= t["limit"] if t["better"] == "lower" else v >= t["limit"])
    return rows, targets


def _cell(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float) and math.isnan(v):
        return "n/a"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def markdown(rows: list[dict], targets: list[dict], setup: Setup, machine: dict) -> str:
    lines = [
        f"legjax bench: {machine['cpu']}, {machine['cores']} cores, {len(machine['devices'])} {machine['platform']} device(s), float64, "
        f"medians of {setup.repeats} repeats after compilation",
        "",
        "| figure | unit | legjax | NumPy loop | solve_ivp | Numba | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        peer_row = r["numpy"] is not None  # a figure the peers run: an empty Numba cell means no Numba
        numba = "not installed" if r["numba"] is None and peer_row and "smc" in r["figure"] else r["numba"]
        lines.append(f"| {r['figure']} | {r['unit']} | {_cell(r['legjax'])} | {_cell(r['numpy'])} | {_cell(r['solve_ivp'])} | {_cell(numba)} | {r['note']} |")
    lines += ["", "| target | measured | limit | met |", "|---|---|---|---|"]
    for t in targets:
        met = "n/a (no Numba)" if t["met"] is None else ("yes" if t["met"] else "no")
        lines.append(f"| {t['target']} | {_cell(t['value'])} | {t['limit']:g} | {met} |")
    return "\n".join(lines)
