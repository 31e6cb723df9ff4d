"""How many CPU threads one imupose process uses, the same for torch and numba.

torch starts one intra-op thread per core it sees and numba's parallel layer as many, even
when the process may run on fewer CPUs (a container, ``taskset``, a batch worker) or when
other processes share them: the threads then oversubscribe the cores and every process
slows down several-fold. :func:`configure` sets one count for both: the environment
variables that torch, OpenMP/MKL and numba read when they start (``OMP_NUM_THREADS``,
``MKL_NUM_THREADS``, ``NUMBA_NUM_THREADS``) and, for libraries already imported,
``torch.set_num_threads`` / ``numba.set_num_threads``.

The default (:func:`default_threads`) is ``OMP_NUM_THREADS`` when the user set it, else
the CPUs this process may run on (``os.sched_getaffinity``), capped at
:data:`MAX_DEFAULT_THREADS`. ``imupose --threads N`` overrides it; ``imupose batch`` runs
each session with 1 thread per worker process unless ``--threads`` says otherwise.

:func:`kernel_status` says whether the compiled (numba) kernels are in use or the torch
fallback runs instead, for the commands' summaries: a missing numba is not an error (the
torch path gives the same numbers, slower) but it is reported.
"""

from __future__ import annotations

import os
import sys

MAX_DEFAULT_THREADS = 16  # beyond this intra-op threads rarely pay on one frame batch
_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; ``os.cpu_count`` elsewhere)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def default_threads() -> int:
    """``OMP_NUM_THREADS`` if set to a positive integer, else the available CPUs capped."""
    given = os.environ.get("OMP_NUM_THREADS", "").strip()
    if given.isdigit() and int(given) > 0:
        return int(given)
    return min(available_cpus(), MAX_DEFAULT_THREADS)


def configure(threads: int | None = None) -> int:
    """Use ``threads`` CPU threads (default :func:`default_threads`) in torch and numba.

    Returns the count applied. Call it before the heavy work; calling it again changes
    the count of the libraries already loaded.
    """
    n = default_threads() if threads is None else int(threads)
    if n < 1:
        raise ValueError(f"threads: expected a positive integer, got {threads!r}")
    for name in _ENV:
        os.environ[name] = str(n)
    torch, numba = sys.modules.get("torch"), sys.modules.get("numba")  # None: not loaded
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
    """``"2 threads (torch 2); compiled kernels: numba 0.60.0"`` for a command summary."""
    n = os.environ.get("OMP_NUM_THREADS") or str(default_threads())
    parts = [f"{n} threads"]
    torch = sys.modules.get("torch")
    if torch is not None:
        parts.append(f"(torch {torch.get_num_threads()})")
    return " ".join(parts) + f"; compiled kernels: {kernel_status()}"
