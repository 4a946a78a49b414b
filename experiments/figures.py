"""Figures 6-16 of the paper, redrawn from legjax runs: the curves on the left, the numbers beside them.

References are dashed, actual signals solid. Force signals are drawn on the regular set only
(|sin θ1| ≥ s_min, MODEL.md §3): the gaps are where the wall force is not observable.
"""

import os

import numpy as np

from experiments.paper import T_SETTLE, Figure
from legjax.io import atomic_path

COLORS = ("C0", "C3")
ROWS = {
    "theta1": (("ise_theta1", "ISE θ1 (rad²·s)"), ("ise_theta1_settled", f"ISE θ1, t ≥ {T_SETTLE:g} s"), ("iae_theta1", "IAE θ1 (rad·s)"), ("t_diverged", "diverged at (s)")),
    "theta2": (("ise_theta2", "ISE θ2 (rad²·s)"), ("iae_theta2", "IAE θ2 (rad·s)"), ("t_diverged", "diverged at (s)")),
    "f": (("ise_f", "ISE f (N²·s)"), ("ise_f_settled", f"ISE f, t ≥ {T_SETTLE:g} s"), ("peak_ef", "peak |e_f| (N)"), ("t_peak_ef", "  at t (s)"), ("masked_fraction", "masked fraction")),
    "e_f": (("ise_f", "ISE f (N²·s)"), ("peak_ef", "peak |e_f| (N)"), ("t_peak_ef", "  at t (s)"), ("error_rate_ef", "  error rate (%)"),
            ("peak_ef_settled", f"peak |e_f|, t ≥ {T_SETTLE:g} s"), ("t_peak_ef_settled", "  at t (s)"), ("error_rate_ef_settled", "  error rate (%)")),
    "tau": (("peak_tau1", "peak |τ1| commanded"), ("peak_tau2", "peak |τ2| commanded"), ("peak_tau_settled", f"peak |τ|, t ≥ {T_SETTLE:g} s"),
            ("saturated_fraction", "time saturated (%)"), ("t_diverged", "diverged at (s)")),
}  # fmt: skip


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fmt(name: str, value, paper: bool = False) -> str:
    if value is None:
        return "no" if name == "t_diverged" and not paper else "—"
    if name == "saturated_fraction":
        return f"{100 * value:.2f}"
    if name.startswith("t_"):
        return f"{value:.2f}"
    return f"{value:.4g}"


def _curves(signal: str, traj) -> tuple[np.ndarray, np.ndarray | None]:
    """(actual, reference) of a signal; force samples off the regular set are NaN."""
    regular = np.asarray(traj.regular)
    if signal == "theta1":
        return np.asarray(traj.theta)[:, 0], np.asarray(traj.theta_ref)[:, 0]
    if signal == "theta2":
        return np.asarray(traj.theta)[:, 1], np.asarray(traj.theta_ref)[:, 1]
    if signal == "f":
        return np.where(regular, np.asarray(traj.f), np.nan), np.asarray(traj.f_ref)
    if signal == "e_f":
        return np.where(regular, np.asarray(traj.f_ref) - np.asarray(traj.f), np.nan), None
    raise ValueError(signal)


def _inset_window(t: np.ndarray, errors: list[np.ndarray], force: bool) -> tuple[float, float, list[int]]:
    """Where to zoom after T_SETTLE, and which runs set the zoom's vertical range.

    Angles: 2 s around the largest error of the run that tracks better there (the paper zooms on
    the fluctuations of its proposed scheme). Forces: 0.4 s around the largest error of either run.
    """
    width = 0.4 if force else 2.0
    late = t >= T_SETTLE + width / 2
    ise = [np.nansum(np.where(late, e, 0.0) ** 2) for e in errors]
    runs = [0, 1] if force else [int(np.argmin(ise))]
    magnitude = np.max([np.where(late & np.isfinite(errors[i]), np.abs(errors[i]), -1.0) for i in runs], axis=0)
    centre = min(float(t[int(np.argmax(magnitude))]), float(t[-1]) - width / 2)
    return centre - width / 2, centre + width / 2, runs


def _table(ax, figure: Figure, metrics: list[dict]) -> None:
    rows, cells = [], []
    with_paper = bool(figure.paper)
    for name, label in ROWS[figure.signal]:
        rows.append(label)
        row = [_fmt(name, m.get(name)) for m in metrics]
        if with_paper:
            row += [_fmt(name, v, paper=True) for v in figure.paper.get(name, (None, None))]
        cells.append(row)
    columns = list(figure.labels) + ([f"paper: {x}" for x in figure.labels] if with_paper else [])
    ax.axis("off")
    table = ax.table(cellText=cells, rowLabels=rows, colLabels=columns, loc="center", cellLoc="right")
    table.auto_set_font_size(False)
    table.set_fontsize(7.5)
    table.scale(1.0, 1.35)
    ax.set_title("legjax, seed 0" + (" · the paper's numbers" if with_paper else ""), fontsize=9)


def draw(directory: str | os.PathLike, figure: Figure, runs: dict) -> list[str]:
    """Write fig<NN>_<slug>.png and .pdf; runs maps a run name to (trajectory, metrics)."""
    plt = _plt()
    trajs = [runs[name][0] for name in figure.runs]
    metrics = [runs[name][1] for name in figure.runs]
    t = np.asarray(trajs[0].t)
    n_axes = 2 if figure.signal == "tau" else 1
    zoom = figure.signal != "tau" and figure.signal != "e_f"
    fig = plt.figure(figsize=(15 if zoom else 13, 4.6 if n_axes == 1 else 6.0), constrained_layout=True)
    grid = fig.add_gridspec(n_axes, 3 if zoom else 2, width_ratios=(1.9, 0.6, 1.25) if zoom else (1.9, 1.25))
    axes = [fig.add_subplot(grid[i, 0]) for i in range(n_axes)]

    if figure.signal == "tau":
        for j, ax in enumerate(axes):
            for traj, label, color in zip(trajs, figure.labels, COLORS):
                ax.plot(t, np.asarray(traj.tau)[:, j], color=color, lw=1.0, label=f"τ{j + 1}, {label}")
            for sign in (1, -1):
                ax.axhline(sign * 200.0, color="k", ls="--", lw=1.0)
            ax.set_ylim(-600, 600)
            ax.set_ylabel(f"τ{j + 1} commanded (N·m)")
            ax.legend(loc="upper right", fontsize=8)
        axes[0].set_title("dashed: the ±200 N·m motor limit; the view is clipped at ±600 N·m", fontsize=8)
    else:
        ax = axes[0]
        curves = [_curves(figure.signal, traj) for traj in trajs]
        reference = curves[0][1]
        if reference is not None:
            ax.plot(t, reference, "k--", lw=1.2, label="reference")
        for (actual, _), label, color in zip(curves, figure.labels, COLORS):
            ax.plot(t, actual, color=color, lw=1.1, label=label)
        if figure.signal == "e_f":
            ax.axhline(0.0, color="k", ls="--", lw=0.8)
        finite = np.concatenate([c[0][np.isfinite(c[0])] for c in curves] + ([reference] if reference is not None else []))
        if reference is not None:  # a diverging run would flatten the picture: keep the reference's scale
            lo, hi = reference.min(), reference.max()
            pad = 0.6 * (hi - lo)
            ax.set_ylim(max(finite.min(), lo - pad), min(finite.max(), hi + pad))
        ax.set_ylabel({"theta1": "θ1 (rad)", "theta2": "θ2 (rad)", "f": "f (N)", "e_f": "e_f = f_d − f (N)"}[figure.signal])
        ax.legend(loc="upper right", fontsize=8)
        if reference is not None:
            errors = [c[0] - reference for c in curves]
            x0, x1, shown = _inset_window(t, errors, force=figure.signal == "f")
            inset = fig.add_subplot(grid[0, 1])
            sel = (t >= x0) & (t <= x1)
            inset.plot(t[sel], reference[sel], "k--", lw=1.0)
            for (actual, _), color in zip(curves, COLORS):
                inset.plot(t[sel], actual[sel], color=color, lw=1.0)
            inset.tick_params(labelsize=7)
            inset.set_title(f"zoom: {x0:.2f}–{x1:.2f} s", fontsize=8)
            y = np.concatenate([reference[sel]] + [curves[i][0][sel] for i in shown])
            y = y[np.isfinite(y)]
            pad = 0.1 * (y.max() - y.min()) + 1e-9
            inset.set_ylim(y.min() - pad, y.max() + pad)
            ax.indicate_inset((x0, y.min(), x1 - x0, y.max() - y.min()), inset_ax=inset, edgecolor="0.4")
    for traj, ax_ in ((traj, ax_) for traj in trajs for ax_ in axes):
        if bool(traj.diverged):
            ax_.axvline(float(traj.t_diverged), color="r", lw=0.8, ls=":")
    axes[-1].set_xlabel("t (s)")
    if any(bool(traj.diverged) for traj in trajs):
        axes[0].text(0.99, 0.02, "red dotted: divergence (the state is frozen from there on)", transform=axes[0].transAxes,
                     ha="right", va="bottom", fontsize=7, color="r")  # fmt: skip
    _table(fig.add_subplot(grid[:, -1]), figure, metrics)
    fig.suptitle(f"Fig. {figure.number} analogue: {figure.title}", fontsize=11)
    written = []
    for ext in ("png", "pdf"):
        path = os.path.join(directory, f"fig{figure.number:02d}_{figure.slug}.{ext}")
        with atomic_path(path) as tmp:  # no creation date in the PDF: the same run gives the same file
            fig.savefig(tmp, dpi=110, format=ext, metadata={"CreationDate": None} if ext == "pdf" else None)
        written.append(path)
    plt.close(fig)
    return written
