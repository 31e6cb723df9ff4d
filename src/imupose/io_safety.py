"""Output files written safely: every file imupose writes goes through this module.

Rules:

1. **Never over an input.** A command declares its input files (:func:`command_inputs`);
   an output that is the same file as one of them (``os.path.samefile``: the same inode,
   so also a hard link or a symlink to it; for paths that do not exist yet, the same
   ``realpath``) is refused before anything is computed or written.
2. **Only regular files are replaced.** An existing output that is a directory, a device
   node (``/dev/full``), a FIFO or a socket is refused, never replaced by a file.
3. **Symlinks: write to the target.** When the output path is a symbolic link to a
   regular file, the new contents replace the *target* (atomically, in the target's
   folder) and the link is kept, as ``open(path, "w")`` would; rules 1-2 apply to the
   target. A dangling link is refused: it would create a file at a place the command
   line does not name.
4. **Atomic.** Data go to a temporary file in the same folder as the final file, named
   ``.imupose-tmp.<host>.<pid>.<random>.<name>`` (hidden; it ends with the real name so
   tools that pick a container by extension still work), are flushed and ``fsync``'d,
   take the permission bits of the file they replace (new files: ``0o666 & ~umask``),
   are ``os.replace``'d onto the final path, and the folder is ``fsync``'d. A reader
   never sees a half-written file; a crash leaves the previous file intact.
5. **Interrupts.** SIGINT (``KeyboardInterrupt``) and SIGTERM during a write remove the
   temporary file, then the process stops as it would have (SIGTERM: the default action,
   re-raised after the clean-up). A SIGTERM handler installed by the program itself
   (e.g. training's "checkpoint and stop") is left alone: the write then completes.
6. **Stale temporary files** of ours (SIGKILL, power loss) are recognised by the name
   pattern and removed from the folder before the next write there, when they were made
   on this host by a process that no longer runs. Being hidden, globs skip them.

Failures (permission denied, a missing folder, a full disk) raise :class:`OutputError`
naming the path, an :class:`~imupose.errors.ImuposeError` (one line on the command line).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import secrets
import signal
import socket
import stat
import threading
from collections.abc import Iterator
from pathlib import Path

from imupose.errors import ImuposeError

TEMP_PREFIX = ".imupose-tmp."
_HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]
_TEMP_RE = re.compile(r"^\.imupose-tmp\.([0-9a-f]{8})\.(\d+)\.[0-9a-f]+\..+$")


class OutputError(ImuposeError):
    """An output path cannot (or must not) be written; the message names the path."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        self.path = os.fspath(path)
        self.reason = reason
        super().__init__(f"{self.path}: cannot write: {reason}")


# --------------------------------------------------------------------------- inputs

_INPUTS: list[str] = []


@contextlib.contextmanager
def command_inputs(*paths) -> Iterator[None]:
    """Within the block, no write may replace any of ``paths`` (``None`` entries skipped).

    Commands wrap their work in this, so that every writer underneath (bundles,
    estimates, exports, reports, checkpoints) refuses to overwrite an input.
    """
    added = [os.fspath(p) for p in paths if p is not None]
    _INPUTS.extend(added)
    try:
        yield
    finally:
        for p in added:
            _INPUTS.remove(p)


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one does not exist (yet): compare where they would be
        return os.path.realpath(a) == os.path.realpath(b)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


# --------------------------------------------------------------------------- checks


def check_output(path: str | os.PathLike, inputs=()) -> Path:
    """The file a write to ``path`` will replace, after the rules of the module doc.

    Args:
        path: the output path as given (``-o``).
        inputs: input paths besides those of the enclosing :func:`command_inputs`.
    Returns:
        the final path (``path`` itself, or a symlink's target).
    Raises:
        OutputError: the path is an input, exists and is not a regular file, is a
            dangling symlink, or its folder does not exist / is not a folder.
    """
    given = os.fspath(path)
    if not given:
        raise OutputError(given, "empty path")
    if given.endswith(("/", os.sep)):
        raise OutputError(given, "expected a file name, got a path ending in a separator")
    final = Path(given)
    try:
        st = os.lstat(final)
    except FileNotFoundError:
        st = None
    except OSError as e:
        raise OutputError(given, e.strerror or str(e)) from None
    if st is not None and stat.S_ISLNK(st.st_mode):
        target = Path(os.path.realpath(final))
        try:
            st = os.stat(target)
        except OSError:
            raise OutputError(given, f"a dangling symbolic link (to {os.readlink(final)}); "
                              "refusing to create its target, name the file directly") from None
        final = target
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise OutputError(given, f"it exists and is {_kind(st.st_mode)}; only a regular "
                          "file is ever replaced")
    folder = final.parent
    if not folder.is_dir():
        what = "does not exist" if not folder.exists() else "is not a folder"
        raise OutputError(given, f"folder {folder} {what}")
    for inp in (*_INPUTS, *(os.fspath(p) for p in inputs if p is not None)):
        if _same_file(os.fspath(final), inp):
            raise OutputError(given, f"it is the input {inp} of this command; refusing to "
                              "overwrite an input (choose another output path)")
    return final


def ensure_output_dir(path: str | os.PathLike) -> Path:
    """Create the output folder ``path`` (and parents); OutputError if that is impossible
    (a file of that name exists, permission denied)."""
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise OutputError(d, "expected a folder, but it exists and is not a folder")
    for inp in _INPUTS:
        if _same_file(os.fspath(d), inp) and not Path(inp).is_dir():
            raise OutputError(d, f"it is the input {inp} of this command")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(d, f"cannot create the folder ({e.strerror or e})") from None
    return d


def check_output_dir(path: str | os.PathLike, names=()) -> Path:
    """Check, creating nothing, that folder ``path`` can take the files ``names``: it is a
    folder or absent, and each existing ``path/name`` passes :func:`check_output`."""
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise OutputError(d, "expected a folder, but it exists and is not a folder")
    if d.is_dir():
        for name in names:
            check_output(d / name)
    return d


# --------------------------------------------------------------------------- temporaries


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def stale_temps(folder: str | os.PathLike) -> list[Path]:
    """Our temporary files in ``folder`` left by dead processes of this host."""
    out = []
    try:
        names = os.listdir(folder)
    except OSError:
        return out
    for name in names:
        m = _TEMP_RE.match(name)
        if m and m.group(1) == _HOST and int(m.group(2)) != os.getpid() \
                and not _pid_alive(int(m.group(2))):
            out.append(Path(folder) / name)
    return out


def remove_stale_temps(folder: str | os.PathLike) -> int:
    """Delete :func:`stale_temps` of ``folder``; returns how many were removed."""
    n = 0
    for p in stale_temps(folder):
        with contextlib.suppress(OSError):
            p.unlink()
            n += 1
    return n


_ACTIVE: set[str] = set()
_LOCK = threading.Lock()
_INSTALLED = {"sigterm": False}


def _on_sigterm(signum, frame) -> None:
    for p in list(_ACTIVE):
        with contextlib.suppress(OSError):
            os.unlink(p)
    _ACTIVE.clear()
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)  # die as SIGTERM would have (exit status -15 / 143)


def _register(tmp: str) -> None:
    with _LOCK:
        if not _ACTIVE and threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
                signal.signal(signal.SIGTERM, _on_sigterm)
                _INSTALLED["sigterm"] = True
        _ACTIVE.add(tmp)


def _unregister(tmp: str) -> None:
    with _LOCK:
        _ACTIVE.discard(tmp)
        if not _ACTIVE and _INSTALLED["sigterm"] and \
                threading.current_thread() is threading.main_thread():
            _INSTALLED["sigterm"] = False
            if signal.getsignal(signal.SIGTERM) is _on_sigterm:
                signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems cannot fsync a directory: the replace is done
        pass
    finally:
        os.close(fd)


def _new_mode(final: Path) -> int:
    try:
        return stat.S_IMODE(os.stat(final).st_mode)
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _os_error(given, e: OSError) -> OutputError:
    if e.errno in (errno.EACCES, errno.EPERM):
        return OutputError(given, "permission denied")
    return OutputError(given, (e.strerror or str(e)).lower())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, inputs=()) -> Iterator[Path]:
    """Yield a temporary path to write in full; on success it replaces ``path``.

    For writers that need a file name (video writers, libraries that open the file
    themselves). The temporary path ends with the final file's name (same extension).
    """
    given = os.fspath(path)
    final = check_output(given, inputs)
    remove_stale_temps(final.parent)
    tmp = final.parent / f"{TEMP_PREFIX}{_HOST}.{os.getpid()}.{secrets.token_hex(4)}.{final.name}"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as e:
        raise _os_error(given, e) from None
    os.close(fd)
    _register(os.fspath(tmp))
    try:
        try:
            yield tmp
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.chmod(tmp, _new_mode(final))
            os.replace(tmp, final)
        except BaseException as e:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            # A write error of this file (disk full, permissions, I/O): one clear line.
            # OSErrors about other files (an input read while writing) pass unchanged.
            if isinstance(e, OSError) and e.filename in (None, os.fspath(tmp), os.fspath(final)):
                raise _os_error(given, e) from None
            raise
    finally:
        _unregister(os.fspath(tmp))
    _fsync_dir(final.parent)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb", inputs=(),
                  encoding: str | None = None) -> Iterator:
    """Yield an open file (``mode`` ``"wb"`` or ``"w"``) whose contents replace ``path``
    atomically when the block ends without an exception (module doc)."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_output mode: expected 'wb' or 'w', got {mode!r}")
    with atomic_path(path, inputs) as tmp:
        text = mode == "w"
        with open(tmp, mode, encoding=(encoding or "utf-8") if text else None,
                  newline="" if text else None) as f:
            yield f
            f.flush()


def write_text(path: str | os.PathLike, text: str, inputs=()) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the final path."""
    with atomic_output(path, "w", inputs) as f:
        f.write(text)
    return Path(path)


def write_bytes(path: str | os.PathLike, data: bytes, inputs=()) -> Path:
    """Write ``data`` to ``path`` atomically; returns the final path."""
    with atomic_output(path, "wb", inputs) as f:
        f.write(data)
    return Path(path)


@contextlib.contextmanager
def scratch_path(folder: str | os.PathLike, name: str) -> Iterator[Path]:
    """Yield a new, empty, hidden scratch file in ``folder`` that is removed when the
    block ends (also on SIGINT / SIGTERM, rule 5; after a SIGKILL, rule 6 removes it).

    For a writer that spools data next to its output before assembling it (the
    temporary-file name pattern of rule 4, ending with ``name``); the file is never
    renamed onto anything.
    """
    folder = Path(folder)
    path = folder / f"{TEMP_PREFIX}{_HOST}.{os.getpid()}.{secrets.token_hex(4)}.{name}"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as e:
        raise _os_error(folder / name, e) from None
    os.close(fd)
    _register(os.fspath(path))
    try:
        yield path
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        _unregister(os.fspath(path))
