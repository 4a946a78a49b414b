"""Rollout metrics of MODEL.md §7, as one jittable function of a trajectory.

Integrals use the left rectangle rule on the dt grid over [0, T]: Σ_{k=0}^{n−2} g(t_k)·dt, the last
sample (t = T) closing the interval. Force metrics are taken on the regular set |sin θ1| ≥ s_min
(MODEL.md §3) and also reported unmasked (suffix ``_unmasked``). With ``t_settle`` the tracking
metrics are also taken over [t_settle, T] only (suffix ``_settled``): every run starts 1 rad off its
reference, and the whole-horizon ISE measures mostly how fast that initial error dies out.
"""

import jax
import jax.numpy as jnp

from legjax.rollout import Trajectory


def _peak(error: jax.Array, f: jax.Array, t: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Peak |e|, its time, and the paper's error rate 100·peak/|f| at that time (%)."""
    magnitude = jnp.where(mask, jnp.abs(error), -1.0)
    i = jnp.argmax(magnitude)
    peak = jnp.maximum(magnitude[i], 0.0)
    f_abs = jnp.abs(f[i])
    rate = 100.0 * peak / jnp.where(f_abs > 1e-12, f_abs, 1e-12)
    return peak, t[i], rate


def compute_metrics(traj: Trajectory, dt: float, t_settle: float | None = None) -> dict[str, jax.Array]:
    """ISE, IAE and ITAE of e_θ1, e_θ2, e_f; peak force error and error rate; torque peaks and
    saturated fraction; divergence. Units: rad²·s, rad·s, rad·s² for angles; N²·s, N·s, N·s² for f.

    t_settle (s, static): also ISE of e_θ1 and e_f, the peak force error with its time and error
    rate, and the peak commanded |τ| of either joint, over t ≥ t_settle (suffix ``_settled``).
    """
    n = traj.t.shape[0]
    w = jnp.ones(n, dtype=traj.t.dtype).at[n - 1].set(0.0) * dt  # left rectangle weights
    e_theta = traj.theta_ref - traj.theta
    e_f = traj.f_ref - traj.f
    regular = traj.regular
    out = {}

    def integrals(name, e, mask=None):
        weight = w if mask is None else w * mask.astype(w.dtype)
        out[f"ise_{name}"] = jnp.sum(weight * e**2)
        out[f"iae_{name}"] = jnp.sum(weight * jnp.abs(e))
        out[f"itae_{name}"] = jnp.sum(weight * traj.t * jnp.abs(e))

    integrals("theta1", e_theta[:, 0])
    integrals("theta2", e_theta[:, 1])
    integrals("f", e_f, regular)
    integrals("f_unmasked", e_f)
    out["peak_ef"], out["t_peak_ef"], out["error_rate_ef"] = _peak(e_f, traj.f, traj.t, regular)
    everywhere = jnp.ones_like(regular)
    out["peak_ef_unmasked"], out["t_peak_ef_unmasked"], out["error_rate_ef_unmasked"] = _peak(e_f, traj.f, traj.t, everywhere)
    if t_settle is not None:
        settled = traj.t >= t_settle
        out["ise_theta1_settled"] = jnp.sum(jnp.where(settled, w, 0.0) * e_theta[:, 0] ** 2)
        out["ise_f_settled"] = jnp.sum(jnp.where(settled & regular, w, 0.0) * e_f**2)
        out["peak_ef_settled"], out["t_peak_ef_settled"], out["error_rate_ef_settled"] = _peak(e_f, traj.f, traj.t, settled & regular)
        out["peak_tau_settled"] = jnp.max(jnp.where(settled[:, None], jnp.abs(traj.tau), 0.0))
    out["masked_fraction"] = 1.0 - jnp.mean(regular.astype(w.dtype))
    peak_tau = jnp.max(jnp.abs(traj.tau), axis=0)
    out["peak_tau1"], out["peak_tau2"] = peak_tau[0], peak_tau[1]
    saturated = jnp.any(traj.tau != traj.tau_applied, axis=1)
    out["saturated_fraction"] = jnp.mean(saturated.astype(w.dtype))
    out["diverged"] = traj.diverged
    out["t_diverged"] = traj.t_diverged
    return out


def metrics_to_json(metrics: dict) -> dict:
    """Plain Python numbers; t_diverged is None when the run did not diverge."""
    out = {}
    for name, value in metrics.items():
        out[name] = bool(value) if name == "diverged" else float(value)
    if not out["diverged"]:
        out["t_diverged"] = None
    return out
