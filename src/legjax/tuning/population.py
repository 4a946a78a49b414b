"""Multi-start search: a population of starting points around Table 2, scored in one vmapped,
jitted call and the best refined by gradient, so that the descent starts in the best basin found.

1. Draw `starts` points: the Table 2 point itself and `starts − 1` others. Each log-space gain is
   Table 2's times 10^U(−spread, spread); the linear gains in [0, 1] (k_ff, k_pv) are uniform on
   their bounds; ẑ(0) keeps Table 2's value (the descent tunes it); everything is projected onto
   the bounds.
2. Score them all with the loss of the first stage (no gradients). If the Table 2 start diverges
   on the training batch its ISEs cannot normalise the loss; the members' median ISEs do instead.
3. Refine the best `keep` with `steps` Adam steps each, every member's gradient by the descent's
   own one-point program (the run's mode), member after member: a vmapped gradient of the K
   members was a second large program per stage (51.7 s of a first run's compiling for sp) that
   computed no faster on this 2-core machine (0.498 against 0.506 s for 4 members, docs/performance.md).
   A point whose rollouts diverge (or whose loss is not finite) scores +inf and is never chosen.
4. Hand the best refined point to the tuner's stages.

Deterministic: the draw comes from `numpy.random.default_rng((seed, 0x5EED))`.

In a multi-process run (`legjax.cluster`) steps 2 and 3 are shared out: each process scores an
equal block of the starting points and refines an equal block of the kept ones, and every process
then holds every score (`cluster.allgather`), so all choose the same point. The starts' blocks are
smaller than one process's whole batch, so their scores agree with a one-process run to round-off
(≈1e-12), not bit for bit; the refinement runs the one-point gradient program whatever the block,
so from the same kept points it agrees bit for bit.
"""

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from legjax import cluster
from legjax.checks import InputError
from legjax.io import json_safe
from legjax.tuning.ledger import bounded_losses
from legjax.tuning.objective import Normalisers
from legjax.tuning.space import TuningSpace


def sample_starts(space: TuningSpace, phi0: np.ndarray, n: int, spread: float, seed: int) -> np.ndarray:
    """(n, d) starting points in φ space; row 0 is phi0 (the Table 2 point)."""
    rng = np.random.default_rng((seed, 0x5EED))
    phis = np.tile(np.asarray(phi0, dtype=np.float64), (n, 1))
    for j, t in enumerate(space.tunables):
        draw = rng.uniform(-1.0, 1.0, size=n - 1)  # one column per tunable, in order: --tune changes the draws
        if t.log:
            phis[1:, j] += spread * math.log(10.0) * draw
        elif t.field != "z0":
            phis[1:, j] = t.lower + (t.upper - t.lower) * 0.5 * (draw + 1.0)
    return np.asarray(space.project(jnp.asarray(phis)))


def _score(aux) -> np.ndarray:
    """The members' losses, +inf where a rollout diverged (`ledger.bounded_losses`): a start is chosen
    from the points that stayed bounded on every training rollout."""
    return bounded_losses(aux)


def typical_normalisers(aux) -> Normalisers | None:
    """The median, over the members none of whose rollouts diverged, of their mean ISEs: the loss's
    scale when the Table 2 start itself diverges (None if every member diverges). Strongly typed,
    as `objective.normalisers_of`'s are: the objective's programs are the same for both
    (a weak scalar compiled every population program a second time, and kept `legjax.ahead`'s
    from being used)."""
    ok = (np.asarray(aux["diverged"]) == 0) & np.isfinite(np.asarray(aux["ise_theta1"])) & np.isfinite(np.asarray(aux["ise_f_smooth"]))
    if not np.any(ok):
        return None
    floor = 1e-12
    dtype = np.asarray(aux["ise_theta1"]).dtype
    return Normalisers(*(jnp.asarray(max(float(np.median(np.asarray(aux[name])[ok])), floor), dtype=dtype)
                         for name in ("ise_theta1", "ise_f_smooth", "ise_theta1_settled")))  # fmt: skip


def population_search(objective, space: TuningSpace, phis: np.ndarray, *, keep: int, steps: int, lr: float, clip: float,
                      spread: float, progress: Callable[[str], None] | None = None, aux=None) -> tuple[np.ndarray, dict]:
    """The best point of the multi-start search from the starting points `phis` (row 0 the Table
    2 point) and its record (for run files and reports). `aux`: the members' scores if already
    evaluated with this objective."""
    say = progress or (lambda text: None)
    starts = phis.shape[0]
    scores = _score(shared_rows(objective.losses, phis) if aux is None else aux)
    if not np.any(np.isfinite(scores)):
        raise InputError(f"every one of the {starts} starting points diverges on the training batch; "
                         "narrow --spread or check the options")  # fmt: skip
    order = np.argsort(scores, kind="stable")[: min(keep, starts)]
    order = order[np.isfinite(scores[order])]
    say(f"legjax.tune: population of {starts}: losses {np.nanmin(scores):.4g} (best) … {np.median(scores[np.isfinite(scores)]):.4g} "
        f"(median of the finite); refining the best {len(order)} for {steps} steps")  # fmt: skip
    best_phi, best = shared_rows(lambda rows: _refine(objective, space, rows, steps=steps, lr=lr, clip=clip), phis[order])
    best_phi = np.asarray(best_phi)
    winner = int(np.argmin(best))
    record = {
        "starts": starts, "keep": len(order), "steps": steps, "spread": spread,
        "start_losses": json_safe(scores.tolist()), "kept": [int(i) for i in order],
        "refined_losses": json_safe(best.tolist()), "chosen": int(order[winner]),
        "table2_loss": json_safe(float(scores[0])), "chosen_loss": float(best[winner]),
    }  # fmt: skip
    say(f"legjax.tune: refined losses {', '.join(f'{v:.4g}' for v in best)}; continuing from start {order[winner]} "
        f"(Table 2 scored {scores[0]:.4g})")  # fmt: skip
    return best_phi[winner], record


def _refine(objective, space: TuningSpace, phis, *, steps: int, lr: float, clip: float) -> tuple[np.ndarray, np.ndarray]:
    """`steps` Adam steps from each row of phis; each row's best point and its score (+inf where it
    never scored a finite loss without divergence). The last evaluation only scores."""
    optimizer = optax.chain(optax.clip_by_global_norm(clip), optax.adam(optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.1)))
    phi = jnp.asarray(phis)
    opt_state = jax.vmap(optimizer.init)(phi)
    update = jax.jit(jax.vmap(optimizer.update))
    best_phi, best = phi, np.full(phi.shape[0], np.inf)
    for step in range(steps + 1):
        grad, aux = _member_gradients(objective, phi)
        score = _score(aux)
        improved = score < best
        best_phi = jnp.where(improved[:, None], phi, best_phi)
        best = np.where(improved, score, best)
        if step == steps:
            break
        ok = jnp.asarray(np.isfinite(score))[:, None] & jnp.all(jnp.isfinite(grad), axis=1, keepdims=True)
        with jax.numpy_dtype_promotion("standard"):
            updates, opt_state = update(jnp.where(ok, grad, 0.0), opt_state, phi)
        phi = jnp.where(ok, space.project(phi + updates), best_phi)  # a diverging member goes back to its best point
    return np.asarray(best_phi), best


def _member_gradients(objective, phi):
    """(gradient, aux) of each row of phi, stacked: the objective's one-point gradient (the program
    the descent's steps run), row after row."""
    rows = [objective(member) for member in phi]  # dispatched one after the other, read once below
    grad, aux = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *rows)
    return grad, jax.tree_util.tree_map(np.asarray, aux)


def shared_rows(fn: Callable, rows: np.ndarray):
    """fn(rows), with the rows shared out over the processes of a multi-process run: process p
    computes fn on block p (equal blocks, the last padded with copies of the final row) and every
    process receives the whole result, rows in order. In one process: fn(rows)."""
    processes, me = cluster.process_count(), cluster.process_index()
    if processes == 1:
        return jax.tree_util.tree_map(np.asarray, fn(jnp.asarray(rows)))
    n = rows.shape[0]
    block = -(-n // processes)
    mine = np.minimum(np.arange(me * block, (me + 1) * block), n - 1)
    out = jax.tree_util.tree_map(np.asarray, fn(jnp.asarray(np.asarray(rows)[mine])))
    return jax.tree_util.tree_map(lambda x: cluster.allgather(x).reshape((processes * block,) + x.shape[1:])[:n], out)
