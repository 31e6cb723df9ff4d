"""Many sessions in parallel on Dask: ``imupose batch``.

A *session* (:class:`Session`) is one bundle, one output and the estimate settings;
:func:`run_session` runs it through ``imupose estimate``'s own code path
(:func:`imupose.pipelines.session.estimate_file`: the output is written atomically, so
after a kill it is either absent or complete) and never raises: a failure comes back as
a :class:`SessionOutcome` with its one-line message, so one bad session stops no other.

:func:`run_sessions` hands the sessions to a Dask ``distributed`` cluster (the optional
extra ``imupose[batch]``): a ``LocalCluster`` of ``workers`` processes, one thread each,
by default, or the scheduler at ``address`` (``tcp://host:8786``) of a real cluster. Dask
does the scheduling; this module only submits one task per session and collects them as
they finish. Sessions whose output already holds a complete estimate
(:func:`output_is_complete`) are skipped, so a rerun after a kill redoes only the
unfinished ones.

Threads: each session runs with ``threads`` CPU threads (default 1: ``workers`` processes
of one thread each use ``workers`` cores without oversubscribing them,
:mod:`imupose.threads`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from imupose.errors import ImuposeError
from imupose.formats.estimate_file import load_estimate
from imupose.temporal import TemporalConfig

SKIPPED, DONE, FAILED = "skipped", "done", "failed"


@dataclasses.dataclass(frozen=True)
class Session:
    """One ``imupose estimate`` run: ``bundle`` -> ``output`` with these settings.

    ``options`` / ``fuse_options`` are typed already (``imupose estimate -O`` /
    ``--fuse-option``, :mod:`imupose.options`); ``smooth`` the temporal stage
    (``--smooth``), None: off.
    """

    name: str
    bundle: str
    output: str
    method: str = "triangulate"
    fuse: bool = False
    reliability: bool = True
    options: dict = dataclasses.field(default_factory=dict)
    fuse_options: dict = dataclasses.field(default_factory=dict)
    smooth: TemporalConfig | None = None


@dataclasses.dataclass(frozen=True)
class SessionOutcome:
    """``status`` is ``done``, ``skipped`` or ``failed`` (then ``error`` says why)."""

    name: str
    status: str
    seconds: float = 0.0
    frames: int = 0
    error: str = ""


def output_is_complete(path: str | os.PathLike) -> bool:
    """Whether ``path`` holds a whole estimate: one that the estimate reader
    (:func:`~imupose.formats.estimate_file.load_estimate`) accepts.

    Atomic writing means an interrupted session leaves no output at all; this check also
    refuses a truncated or foreign file that happens to sit at the output path.
    """
    if not os.path.isfile(path):
        return False
    try:
        load_estimate(path)
    except ImuposeError:
        return False
    return True


def one_line(e: BaseException) -> str:
    """A session's failure as one line: the input error's own message, or the type and
    message of anything else."""
    if isinstance(e, ImuposeError):
        text = str(e)
    elif isinstance(e, OSError) and e.filename is not None:
        text = f"{e.filename}: {e.strerror or type(e).__name__}"
    else:
        text = f"{type(e).__name__}: {e}"
    return " ".join(text.split())[:500]


def run_session(session: Session, threads: int = 1) -> SessionOutcome:
    """Run one session (in a Dask worker, or here); a failure is returned, not raised."""
    from imupose.pipelines.session import estimate_file
    from imupose.threads import configure

    configure(threads)
    tic = time.perf_counter()
    try:
        done = estimate_file(session.bundle, session.output, session.method,
                             fuse=session.fuse, fuse_options=dict(session.fuse_options),
                             reliability=session.reliability, progress=False,
                             options=dict(session.options), smooth=session.smooth)
    except Exception as e:  # one failed session must not stop the others
        return SessionOutcome(session.name, FAILED, time.perf_counter() - tic,
                              error=one_line(e))
    return SessionOutcome(session.name, DONE, time.perf_counter() - tic,
                          frames=done.num_frames)


def _client(workers: int, address: str | None):
    """A Dask client: the scheduler at ``address``, or a new local cluster."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as e:
        raise ImuposeError("imupose batch needs Dask: pip install 'imupose[batch]' "
                           f"(dask[distributed]); {e}") from None
    if address:
        try:
            return Client(address, timeout="20s"), None
        except (OSError, TimeoutError) as e:
            raise ImuposeError(f"--address {address}: expected a reachable Dask scheduler, "
                               f"got {one_line(e)}") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.CRITICAL)
    return Client(cluster), cluster


def run_sessions(
    sessions: Sequence[Session],
    workers: int = 1,
    address: str | None = None,
    threads: int = 1,
    on_outcome: Callable[[SessionOutcome], None] | None = None,
    stats: dict[str, float] | None = None,
) -> list[SessionOutcome]:
    """Run ``sessions`` on Dask; skipped ones (complete output) first, then the rest as
    they finish, each passed to ``on_outcome`` too. Returns one outcome per session.

    ``stats``, when a dict, gets ``startup`` (seconds to start or reach the cluster) and
    ``running`` (seconds from the first submission to the last result)."""
    names = [s.name for s in sessions]
    if len(set(names)) != len(names):
        raise ImuposeError("batch: expected distinct session names, got "
                           f"{sorted({n for n in names if names.count(n) > 1})}")
    outputs = [str(Path(s.output).resolve()) for s in sessions]
    if len(set(outputs)) != len(outputs):
        raise ImuposeError("batch: expected one output path per session, got sessions "
                           "writing the same file")
    outcomes: list[SessionOutcome] = []
    todo = []
    for s in sessions:
        if output_is_complete(s.output):
            outcomes.append(SessionOutcome(s.name, SKIPPED))
            if on_outcome:
                on_outcome(outcomes[-1])
        else:
            todo.append(s)
    if not todo:
        return outcomes
    tic = time.perf_counter()
    client, cluster = _client(workers, address)  # a clear error if Dask is missing
    from dask.distributed import as_completed
    if stats is not None:
        stats["startup"] = time.perf_counter() - tic
    tic = time.perf_counter()
    try:
        futures = {client.submit(run_session, s, threads, key=f"imupose-session-{s.name}",
                                 pure=False): s for s in todo}
        for future in as_completed(futures):
            s = futures[future]
            try:
                outcome = future.result()
            except Exception as e:  # the worker died (KilledWorker) or could not run it
                outcome = SessionOutcome(s.name, FAILED, error=one_line(e))
            outcomes.append(outcome)
            if on_outcome:
                on_outcome(outcome)
        if stats is not None:
            stats["running"] = time.perf_counter() - tic
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return outcomes
