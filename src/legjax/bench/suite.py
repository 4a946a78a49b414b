"""What `python -m legjax.bench` measures, each figure a median of repeats after compilation.

All figures come from one process on one machine. legjax's batch runs are sharded over every
visible device (on a CPU the command makes one XLA host device per core); the Numba batch uses
`prange` over the same cores.
"""

import os
import platform
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import legjax
from legjax.bench import peers
from legjax.profiling import median_time
from legjax.sharding import sharded_vmap


class Setup(NamedTuple):
    T: float  # horizon (s)
    batch: int  # rollouts per batch figure
    repeats: int
    peer_T: float  # horizon of the slow peers (NumPy loop, solve_ivp); their times are scaled to T
    grad_batch: int  # seeds in the tuning loss
    grad_T: tuple[float, ...]  # horizons of the gradient memory figures
    grad_scheme: str = "sp"  # whose tuning loss is differentiated
    # The tuned leaves: issue 10's set, the 7 gains of Table 2 (the tuner's default adds k_ff and
    # ẑ(0) and k_pv, 14 leaves in all for sp at N = 4; docs/tuning.md has their cost). None: the scheme's default set.
    grad_tune: tuple[str, ...] | None = ("omega_o", "omega_c", "b0", "Kp", "Kf", "Delta")

    @property
    def single_repeats(self) -> int:
        """Repeats of the single-rollout figures (milliseconds each: many, for a steady median)."""
        return 7 * self.repeats


FULL = Setup(T=30.0, batch=1024, repeats=5, peer_T=30.0, grad_batch=4, grad_T=(10.0, 30.0))
# Rollouts per compiled batch call, as `python -m legjax.mc` runs them: the trajectories of a call
# are held in memory (2 MB per 30 s rollout), so a whole 1024-batch would stream 2 GB per step block.
CHUNK = 256
# --quick checks that every figure is produced: smc's loss gradient compiles in a fraction of sp's.
QUICK = Setup(T=3.0, batch=8, repeats=2, peer_T=0.2, grad_batch=1, grad_T=(3.0, 6.0), grad_scheme="smc", grad_tune=None)


def compile_time(jitted, *args):
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def temp_memory_mb(compiled) -> float:
    """XLA's own count of the compiled program's temporary buffers (MB): deterministic, unlike RSS."""
    analysis = compiled.memory_analysis()
    return getattr(analysis, "temp_size_in_bytes", float("nan")) / 1e6


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            names = [line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    return {"cpu": cpu, "cores": cores, "platform": jax.default_backend(), "devices": [str(d) for d in jax.devices()], "python": sys.version.split()[0]}


def _scipy():
    try:
        import scipy
    except ImportError:
        return None
    return scipy


def versions() -> dict:
    import optax

    scipy = _scipy()
    return {
        "legjax": legjax.__version__, "jax": jax.__version__, "optax": optax.__version__, "numpy": np.__version__,
        "scipy": scipy.__version__ if scipy else None, "numba": peers.numba.__version__ if peers.numba is not None else None,
    }  # fmt: skip


def _sharded_ise(config, params, n_devices: int):
    """jit(vmap) of ISE θ1 over PRNG keys, the batch sharded over the devices (metrics folded in the
    scan, no trajectory kept). `legjax.mc` gives each device whole chunks of its own instead, so that
    a sample's bits do not depend on the device count; its throughput over device and process
    layouts is `python -m legjax.bench.scaling`'s (docs/scaling.md)."""
    def ise(key):
        return legjax.rollout_metrics(config, params, key)["ise_theta1"]

    return sharded_vmap(ise, devices=jax.devices()[:n_devices])


def rollout_figures(setup: Setup, log) -> dict:
    """Single rollouts, batches and compile times of smc and sp; one rhmpc rollout."""
    out = {}
    for scheme in ("smc", "sp"):
        config, params = legjax.configure(scheme, T=setup.T)
        key = jax.random.PRNGKey(0)
        compiled, _ = compile_time(jax.jit(legjax.rollout, static_argnums=0), config, params, key)  # timed by compile_figures
        out[f"{scheme}_rollout_s"] = median_time(lambda: compiled(params, key), setup.single_repeats)
        # θ1 alone, what the peers return: XLA then leaves out the other outputs' writes.
        theta1, _ = compile_time(jax.jit(lambda p, k, config=config: legjax.rollout(config, p, k).theta[:, 0]), params, key)
        out[f"{scheme}_rollout_theta1_s"] = median_time(lambda: theta1(params, key), setup.single_repeats)
        out[f"{scheme}_steps"] = config.n_steps
        log(f"{scheme}: one {setup.T:g} s rollout {out[f'{scheme}_rollout_s'] * 1e3:.1f} ms "
            f"(θ1 only {out[f'{scheme}_rollout_theta1_s'] * 1e3:.1f} ms)")  # fmt: skip

        n_dev = len(jax.devices())
        batch = -(-setup.batch // n_dev) * n_dev
        chunk = min(batch, -(-CHUNK // n_dev) * n_dev)
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(-(-batch // chunk) * chunk))
        chunks = [keys[i : i + chunk] for i in range(0, keys.shape[0], chunk)]
        fn = _sharded_ise(config, params, n_dev)
        compiled_batch, cb = compile_time(fn, chunks[0])
        seconds = median_time(lambda: [compiled_batch(c) for c in chunks], max(1, setup.repeats // 2))
        out[f"{scheme}_batch"] = batch
        out[f"{scheme}_batch_chunk"] = chunk
        out[f"{scheme}_batch_compile_s"] = cb
        out[f"{scheme}_batch_s"] = seconds
        out[f"{scheme}_batch_steps_per_s"] = keys.shape[0] * config.n_steps / seconds
        out[f"{scheme}_batch_temp_mb"] = temp_memory_mb(compiled_batch)
        log(f"{scheme}: {batch} rollouts in chunks of {chunk} in {seconds:.2f} s over {n_dev} device(s), "
            f"{out[f'{scheme}_batch_steps_per_s'] / 1e6:.2f} M steps/s (compile {cb:.1f} s)")  # fmt: skip

    # The receding-horizon MPC: a QP every 10 ms (issue 13's bound: ≤ 20× one smc rollout).
    config, params = legjax.configure("rhmpc", T=setup.T)
    compiled, _ = compile_time(jax.jit(legjax.rollout, static_argnums=0), config, params, key)
    out["rhmpc_rollout_s"] = median_time(lambda: compiled(params, key), setup.single_repeats)
    out["rhmpc_qps"] = -(-(config.n_steps + 1) // config.mpc_steps)
    log(f"rhmpc: one {setup.T:g} s rollout {out['rhmpc_rollout_s'] * 1e3:.1f} ms ({out['rhmpc_qps']} QPs), "
        f"{out['rhmpc_rollout_s'] / out['smc_rollout_s']:.1f}× smc")  # fmt: skip
    return out


def compile_figures(setup: Setup, log) -> dict:
    """Compile time of one rollout of every scheme (lower + compile; nothing runs)."""
    out = {}
    for scheme in legjax.SCHEMES:
        config, params = legjax.configure(scheme, T=setup.T)
        _, out[f"compile_{scheme}_s"] = compile_time(jax.jit(legjax.rollout, static_argnums=0), config, params, jax.random.PRNGKey(0))
    log("compile: " + ", ".join(f"{s} {out[f'compile_{s}_s']:.1f} s" for s in legjax.SCHEMES))
    return out


# How far each peer's θ1 may be from legjax's (rad): the NumPy and Numba loops do the same
# arithmetic (round-off, 1e-14 seen); solve_ivp's RK45 is another integrator (1.7e-12 seen).
PEER_TOLERANCE = {"numpy": 1e-10, "solve_ivp": 1e-8, "numba": 1e-10}


class PeerMismatch(RuntimeError):
    """A peer does not compute legjax's problem: its timings would compare nothing."""


def _check_peer(name: str, theta1: np.ndarray, reference: np.ndarray) -> float:
    deviation = float(np.max(np.abs(theta1 - reference)))
    if not deviation <= PEER_TOLERANCE[name]:
        raise PeerMismatch(f"{name}: max |θ1 − θ1(legjax)| = {deviation:.3g} rad exceeds {PEER_TOLERANCE[name]:g} rad")
    return deviation


def peer_figures(setup: Setup, log) -> dict:
    """The same smc problem in Numba, NumPy and solve_ivp; each must match legjax's θ1 (PeerMismatch).

    Numba is timed first, so that its compile time is that of cold functions (solve_ivp's
    right-hand side calls the same Numba kernels). The peers' batches are one rollout after another
    on one core, reported scaled to every core (perfect parallel scaling, the most they could reach),
    so that every batch figure compares the same cores.
    """
    config, params = legjax.configure("smc", T=setup.T)
    traj = legjax.rollout(config, params, jax.random.PRNGKey(0))
    d = np.asarray(traj.d)
    theta1 = np.asarray(traj.theta)[:, 0]
    g = params.gains
    gains = np.array([*np.asarray(g.Kp), float(g.Kf), float(g.Delta)])
    x0, p, dt = np.asarray(params.x0), np.asarray(params.plant.p), config.dt
    steps = config.n_steps
    cores = machine()["cores"]
    out = {"peer_T": setup.peer_T, "cores": cores}
    kernels = peers.numba_kernels()
    if kernels is None:
        log("numba: not installed (pip install -e '.[bench]')")
    else:
        single, batch_fn = kernels
        buffer = np.empty(d.shape[0])
        t0 = time.perf_counter()
        single(d, dt, x0, gains, p, buffer)
        out["numba_compile_s"] = time.perf_counter() - t0
        out["numba_max_abs_dtheta1"] = _check_peer("numba", buffer, theta1)
        out["numba_rollout_s"] = median_time(lambda: single(d, dt, x0, gains, p, buffer), setup.single_repeats)
        rng = np.random.default_rng(0)
        n_dev = len(jax.devices())
        batch = -(-setup.batch // n_dev) * n_dev
        hold = np.repeat(rng.uniform(-1, 1, (batch, -(-d.shape[0] // 100), 2)), 100, axis=1)[:, : d.shape[0]]
        ds = np.ascontiguousarray(hold)
        t0 = time.perf_counter()
        batch_fn(ds[:2], dt, x0, gains, p)
        out["numba_batch_compile_s"] = time.perf_counter() - t0
        seconds = median_time(lambda: batch_fn(ds, dt, x0, gains, p), max(1, setup.repeats // 2))
        out["numba_batch_s"] = seconds
        out["numba_batch_steps_per_s"] = batch * steps / seconds
        out["numba_threads"] = peers.numba.get_num_threads()
        log(f"numba: one rollout {out['numba_rollout_s'] * 1e3:.1f} ms (compile {out['numba_compile_s']:.2f} s, cold); "
            f"{batch} rollouts {seconds:.2f} s on {out['numba_threads']} threads")  # fmt: skip
    n_peer = round(setup.peer_T / dt) + 1
    scale = steps / (n_peer - 1)
    candidates = [("numpy", peers.numpy_rollout)]
    if _scipy() is not None:
        candidates.append(("solve_ivp", peers.solve_ivp_rollout))
    else:
        log("solve_ivp: SciPy is not installed (pip install -e '.[bench]')")
    for name, fn in candidates:
        result = fn(d[:n_peer], dt, x0, gains, p)
        out[f"{name}_max_abs_dtheta1"] = _check_peer(name, result, theta1[:n_peer])
        seconds = median_time(lambda fn=fn: fn(d[:n_peer], dt, x0, gains, p), max(1, min(3, setup.repeats)))
        out[f"{name}_rollout_s"] = seconds * scale
        out[f"{name}_batch_steps_per_s"] = cores * steps / out[f"{name}_rollout_s"]
        log(f"{name}: one {setup.T:g} s rollout {out[f'{name}_rollout_s']:.2f} s (max |Δθ1| vs legjax {out[f'{name}_max_abs_dtheta1']:.1e})")
    return out


def gradient_figures(setup: Setup, log) -> dict:
    """One gradient of the tuning loss (sp; smc with --quick) as `legjax.tune` sets it up: the loss,
    reverse mode (checkpointed) and forward mode, at every horizon of setup.grad_T."""
    from legjax.tuning.options import TuneOptions
    from legjax.tuning.problem import gradient_problem

    out = {}
    for T in setup.grad_T:
        phi, loss, objective = gradient_problem(setup.grad_scheme, T, setup.grad_batch, setup.grad_tune)
        fns = {"loss": jax.jit(loss), "reverse": objective("reverse"), "forward": objective("forward")}
        for name, fn in fns.items():
            compiled, c = compile_time(fn, phi)
            tag = f"grad_{name}_T{T:g}"
            out[f"{tag}_compile_s"] = c
            out[f"{tag}_temp_mb"] = temp_memory_mb(compiled)
            out[f"{tag}_s"] = median_time(lambda compiled=compiled: compiled(phi), max(1, min(7, 2 * setup.repeats)))
            log(f"{setup.grad_scheme} tuning loss, T = {T:g} s, {setup.grad_batch} seeds: {name} {out[f'{tag}_s']:.2f} s, {out[f'{tag}_temp_mb']:.0f} MB temp (compile {c:.1f} s)")
    out["grad_T"] = list(setup.grad_T)
    out["grad_batch"] = setup.grad_batch
    out["grad_scheme"] = setup.grad_scheme
    out["grad_params"] = int(phi.shape[0])
    out["grad_default_mode"] = TuneOptions(setup.grad_scheme).mode
    return out


def default_gradient_figures(scheme: str, log, repeats: int = 5, **overrides) -> dict:
    """The tuner's own problem for `scheme` as the command line sets it up (TuneOptions.recommended:
    for sp the `realistic` family, 8 scenarios, its default leaves) at the horizon of each stage: the
    loss (the objective's population program on one row), the gradient in the tuner's default mode
    and in the other, each with its compile time (lower + compile), its time and XLA's temporary
    memory. The gradient programs are the ones `legjax.tune` runs (Objective.programs). overrides:
    TuneOptions fields (--quick's short horizon)."""
    from legjax.tuning.optimize import Tuner
    from legjax.tuning.options import TuneOptions

    options = TuneOptions.recommended(scheme, **overrides)
    tuner = Tuner(options)
    phi = jnp.asarray(tuner.space.encode(tuner.params.gains))
    out = {"default_grad_scheme": scheme, "default_grad_params": int(phi.shape[0]), "default_grad_batch": options.batch,
           "default_grad_mode": options.mode, "default_grad_T": [], "default_grad_scenario": options.scenario}  # fmt: skip
    for stage in sorted({tuner.stage(0), tuner.stage(options.steps - 1)}):
        T = tuner.horizon(stage)
        out["default_grad_T"].append(T)
        objective = tuner.objective(stage)
        programs = {"loss": objective.programs(phi, 1)[0]}
        for mode in ("forward", "reverse"):
            programs[mode] = objective._replace(mode=mode).programs(phi)[-1]
        for name, (fn, *args) in programs.items():
            compiled, c = compile_time(fn, *args)
            tag = f"default_grad_{name}_T{T:g}"
            out[f"{tag}_compile_s"] = c
            out[f"{tag}_temp_mb"] = temp_memory_mb(compiled)
            out[f"{tag}_s"] = median_time(lambda fn=fn, args=args: fn(*args), repeats)
            log(f"{scheme} tuner's own loss ({options.scenario}, {options.batch} scenarios, {phi.shape[0]} leaves), T = {T:g} s: "
                f"{name} {out[f'{tag}_s']:.2f} s, {out[f'{tag}_temp_mb']:.0f} MB temp (compile {c:.1f} s)")  # fmt: skip
    return out
