"""How many CPU threads one imupose process uses, the same for torch and numba.

torch starts one intra-op thread per core it sees and numba's parallel layer as many, even
when the process may run on fewer CPUs (a container, ``taskset``, a batch worker) or when
other processes share them: the threads then oversubscribe the cores and every process
slows down several-fold. :func:`configure` sets one count for both: the environment
variables that torch, OpenMP/MKL and numba read when they start (``OMP_NUM_THREADS``,
``MKL_NUM_THREADS``, ``NUMBA_NUM_THREADS``) and, for libraries already imported,
``torch.set_num_threads`` / ``numba.set_num_threads``.

The default (:func:`default_threads`) is ``OMP_NUM_THREADS`` when the user set it, else
the CPUs this process may run on (``os.sched_getaffinity``) that other work does not
already keep busy (:func:`idle_cpus` of :func:`load_average`: the load average, or the
tasks runnable at the start if more), at least 1 and at most :data:`MAX_DEFAULT_THREADS`.
Why the load counts: torch splits every elementwise op over its threads and waits for
all of them at the op's end; when another process holds the core one of them needs,
each op waits for a scheduler slice (and spins meanwhile). On 2 shared cores at load ~6
one ``addcmul_`` on 360 k floats took 13-20 ms with 2 threads and 0.15 ms with 1; ORN's
torch fusion (thousands of such ops per frame) ran ~10x slower with 2 threads than with
1, and ``imupose demo``'s PSM stage 25x (``benchmarks/command_vs_kernel.py`` times the
command per stage). ``imupose --threads N`` overrides it; ``imupose batch`` runs each
session with 1 thread per worker process unless ``--threads`` says otherwise.

:func:`kernel_status` says whether the compiled (numba) kernels are in use or the torch
fallback runs instead, for the commands' summaries: a missing numba is not an error (the
torch path gives the same numbers, slower) but it is reported.
"""

from __future__ import annotations

import os
import sys

MAX_DEFAULT_THREADS = 16  # beyond this intra-op threads rarely pay on one frame batch
_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
_CHOSEN: str | None = None  # what the last default choice saw, for summary()


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; ``os.cpu_count`` elsewhere)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def load_average() -> float | None:
    """How many CPUs other work keeps busy: the larger of the 1-minute load average and
    the tasks runnable right now besides this one (``/proc/loadavg``'s 4th field; the
    average lags a minute behind, so two processes started together would each miss the
    other). None where neither is known."""
    try:
        with open("/proc/loadavg", encoding="ascii") as f:
            fields = f.read().split()
        return max(float(fields[0]), float(int(fields[3].split("/")[0]) - 1))
    except (OSError, ValueError, IndexError):  # not Linux
        pass
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):  # Windows
        return None


def idle_cpus(cpus: int, load: float | None) -> int:
    """Of ``cpus`` CPUs, those the machine's ``load`` leaves free, at least 1.

    The load average counts runnable processes on all ``os.cpu_count()`` CPUs; the share
    that falls on this process's ``cpus`` is taken as proportional. ``load`` None: all.
    """
    if load is None or not load >= 0:
        return cpus
    total = max(cpus, os.cpu_count() or cpus)
    busy = load * cpus / total
    return max(1, min(cpus, int(cpus - busy + 0.5)))


def default_threads(load: float | None = None) -> int:
    """``OMP_NUM_THREADS`` if set to a positive integer, else the idle available CPUs
    (:func:`idle_cpus`, at ``load``, read now when not given), capped at
    :data:`MAX_DEFAULT_THREADS`."""
    given = os.environ.get("OMP_NUM_THREADS", "").strip()
    if given.isdigit() and int(given) > 0:
        return int(given)
    load = load_average() if load is None else load
    return min(idle_cpus(available_cpus(), load), MAX_DEFAULT_THREADS)


def configure(threads: int | None = None) -> int:
    """Use ``threads`` CPU threads (default :func:`default_threads`) in torch and numba.

    Returns the count applied. Call it before the heavy work; calling it again changes
    the count of the libraries already loaded.
    """
    global _CHOSEN
    load = load_average() if threads is None else None  # read once: chosen and reported
    n = default_threads(load) if threads is None else int(threads)
    if threads is None and not os.environ.get("OMP_NUM_THREADS", "").strip().isdigit():
        _CHOSEN = f"{available_cpus()} CPUs" + ("" if load is None else f", load {load:.1f}")
    else:
        _CHOSEN = None
    if n < 1:
        raise ValueError(f"threads: expected a positive integer, got {threads!r}")
    torch, numba = sys.modules.get("torch"), sys.modules.get("numba")  # None: not loaded
    for name in _ENV:
        os.environ[name] = str(n)
    if numba is not None:
        # numba re-reads NUMBA_NUM_THREADS at every compilation and refuses a value other
        # than its launched pool's ("Cannot set NUMBA_NUM_THREADS to a different value
        # once the threads have been launched"): the variable keeps the pool's size.
        os.environ["NUMBA_NUM_THREADS"] = str(numba.config.NUMBA_NUM_THREADS)
    if numba is not None:
        # numba's pool was sized at its import (NUMBA_NUM_THREADS then): never above it.
        # First: starting its OpenMP layer can reset the OpenMP count torch shares.
        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    if torch is not None:
        torch.set_num_threads(n)
    return n


def kernel_status() -> str:
    """``"numba 0.60.0"`` or ``"torch fallback (numba not importable: ...)"``."""
    try:
        import numba
    except Exception as e:  # ImportError, or a broken llvmlite raising anything else
        return f"torch fallback (numba not importable: {' '.join(str(e).split())[:120]})"
    return f"numba {numba.__version__}"


def summary() -> str:
    """``"2 threads (torch 2; default for 2 CPUs, load 0.3); compiled kernels: numba
    0.60.0"`` for a command summary."""
    n = os.environ.get("OMP_NUM_THREADS") or str(default_threads())
    inner = []
    torch = sys.modules.get("torch")
    if torch is not None:
        inner.append(f"torch {torch.get_num_threads()}")
    if _CHOSEN is not None:
        inner.append(f"default for {_CHOSEN}")
    text = f"{n} threads" + (f" ({'; '.join(inner)})" if inner else "")
    return text + f"; compiled kernels: {kernel_status()}"
