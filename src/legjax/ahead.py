"""Compile ahead: the programs a long run needs later, compiled on a second thread while it computes.

A rollout's loop runs on one core (XLA:CPU hoists it into one function, docs/performance.md), so
while a tuning run computes, a second core is idle; and XLA releases Python's lock while it
compiles. `CompileAhead` uses that core: the run submits the programs of its later phases in the
order it will need them, and one worker thread traces, lowers and compiles each
(`jitted.lower(*args).compile()`). JAX keeps what the worker compiled in the jitted function's own
caches (and in the persistent compilation cache, where it is on), so the run's later call of the
same function with arguments of the same shapes and dtypes runs it without compiling.

    ahead = CompileAhead()
    ahead.submit(batch_metrics_jit, config, params, keys)   # returns at once
    ...                                                     # the run computes meanwhile
    batch_metrics_jit(config, params, keys)                 # compiled already: runs at once
    ahead.close()

Only functions wrapped by `precompilable` take part. Their calls look for their own program among
the submitted ones (static arguments, tree structure, and each leaf's shape, dtype and weak type):
a program the worker is compiling is waited for (it is done sooner than a second compile would
be), a queued one is taken out of the queue and compiled by the caller as before. Nothing that is
computed changes: the same function, traced from the same arguments' types, gives the same
program whichever thread compiles it. A submitted call that fails in the worker is dropped
(`failures`); the run's own call then compiles it and raises whatever it raises.
"""

import collections
import dataclasses
import functools
import threading
from collections.abc import Callable
from typing import Any

import jax

_ACTIVE: "CompileAhead | None" = None  # the open CompileAhead, consulted by precompilable calls
THREAD_NAME = "legjax-compile-ahead"


def _leaf_type(x) -> Any:
    try:
        aval = jax.typeof(x)
    except TypeError:
        return ("python", type(x), x)
    return (aval.shape, str(aval.dtype), bool(getattr(aval, "weak_type", False)))


class Precompilable:
    """A jitted function whose programs `CompileAhead.submit` can compile ahead; called like it."""

    def __init__(self, jitted, static_argnums: tuple[int, ...] = ()):
        self._jitted = jitted
        self._static = frozenset(static_argnums)
        functools.update_wrapper(self, jitted)

    def key(self, args: tuple, kwargs: dict):
        """What identifies the program a call runs: static arguments by value, the others by type."""
        static = tuple(a for i, a in enumerate(args) if i in self._static)
        dynamic = [a for i, a in enumerate(args) if i not in self._static]
        leaves, tree = jax.tree_util.tree_flatten((dynamic, kwargs))
        return (id(self), static, tree, tuple(_leaf_type(x) for x in leaves))

    def __call__(self, *args, **kwargs):
        active = _ACTIVE
        if active is not None and not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs))):
            active.before_call(self.key(args, kwargs))
        return self._jitted(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self._jitted.lower(*args, **kwargs)

    def __getattr__(self, name):  # the rest of the jitted function's interface (_cache_size, trace, …)
        if name == "_jitted":
            raise AttributeError(name)
        return getattr(self._jitted, name)


def precompilable(jitted=None, *, static_argnums: tuple[int, ...] = ()):
    """Wrap a jitted function (or, as a decorator with static_argnums, jit and wrap one)."""
    if jitted is None:
        return lambda fn: Precompilable(jax.jit(fn, static_argnums=static_argnums), static_argnums)
    return Precompilable(jitted, static_argnums)


@dataclasses.dataclass(eq=False)
class _Job:
    fn: Precompilable | None
    args: tuple
    kwargs: dict
    key: Any
    build: Callable | None = None  # or: a thunk, run in the worker, that submits programs itself
    state: str = "queued"  # → running → done, or taken (the run's own call compiles it)
    done: threading.Event = dataclasses.field(default_factory=threading.Event)


class CompileAhead:
    """One worker thread that compiles submitted programs in order (see the module docstring).

    A context manager: on exit the queue is dropped and the running compile is waited for, so no
    thread outlives the run. While open it is the one `precompilable` calls consult."""

    def __init__(self):
        self._cv = threading.Condition()
        self._queue: collections.deque[_Job] = collections.deque()
        self._jobs: dict[Any, _Job] = {}
        self._closed = False
        self._busy = False
        self.compiled = 0
        self.waited = 0  # calls that found their program compiling and waited for it
        self.taken = 0  # calls that took their program out of the queue
        self.failures: list[str] = []
        self._thread = threading.Thread(target=self._work, name=THREAD_NAME, daemon=True)

    def __enter__(self):
        global _ACTIVE
        _ACTIVE = self
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self) -> None:
        global _ACTIVE
        with self._cv:
            self._closed = True
            for job in self._queue:
                job.state = "taken"
                job.done.set()
            self._queue.clear()
            self._cv.notify_all()
        if self._thread.is_alive():
            self._thread.join()
        if _ACTIVE is self:
            _ACTIVE = None

    def submit(self, fn: Precompilable, *args, **kwargs) -> None:
        """Queue fn's program for these arguments (their shapes and dtypes; values do not matter)."""
        if not isinstance(fn, Precompilable):
            raise TypeError(f"{fn!r} is not precompilable (legjax.ahead.precompilable)")
        key = fn.key(args, kwargs)
        with self._cv:
            if self._closed or key in self._jobs:
                return
            job = _Job(fn, args, kwargs, key)
            self._jobs[key] = job
            self._queue.append(job)
            self._cv.notify()

    def submit_all(self, programs) -> None:
        """submit(*program) for each (function, *arguments) in `programs`, in order."""
        for fn, *args in programs:
            self.submit(fn, *args)

    def defer(self, build: Callable[[], None]) -> None:
        """Run build() in the worker, in queue order: for submissions whose arguments take work to
        make (drawing a batch, reading a file), so that the run does not wait for them."""
        with self._cv:
            if not self._closed:
                self._queue.append(_Job(None, (), {}, None, build=build))
                self._cv.notify()

    @property
    def busy(self) -> bool:
        """Whether the worker is compiling now (close() then waits for that compile to end)."""
        return self._busy

    def join(self) -> None:
        """Wait until the worker has nothing left to do (for tests and measurements)."""
        with self._cv:
            while (self._queue or self._busy) and not self._closed:
                self._cv.wait()

    def before_call(self, key) -> None:
        """Called by a precompilable call before it runs: a queued program is taken out of the queue
        (the call compiles it), a running one is waited for. (Compiling the queue's next programs
        on this thread while it waits was tried: on a 2-core machine two XLA compiles at once
        finish no sooner than one after the other, each already using about 1.4 cores, and the
        main job took 346 s against 320 s; docs/performance.md, "Compiling ahead".)"""
        with self._cv:
            job = self._jobs.get(key)
            if job is None or job.state in ("done", "taken"):
                return
            if job.state == "queued":
                job.state = "taken"
                self._queue.remove(job)
                self.taken += 1
                return
            self.waited += 1
        job.done.wait()

    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closed:
                    self._cv.wait()  # (notify_all for join wakes this too; it waits again)
                if self._closed:
                    return
                job = self._queue.popleft()
                job.state = "running"
                self._busy = True
            try:
                if job.build is not None:
                    job.build()
                else:
                    job.fn.lower(*job.args, **job.kwargs).compile()
                    self.compiled += 1
            except Exception as err:  # noqa: BLE001 - the run's own call compiles it again and reports the error
                self.failures.append(f"{getattr(job.fn, '__name__', 'build')}: {type(err).__name__}: {err}")
            finally:
                with self._cv:
                    job.state = "done"
                    self._busy = False
                    self._cv.notify_all()
                job.done.set()

    def summary(self) -> str:
        text = f"compiled ahead: {self.compiled} programs; {self.waited} calls waited for theirs, {self.taken} took theirs from the queue"
        return text + (f"; {len(self.failures)} failed: {self.failures[0]}" if self.failures else "")
