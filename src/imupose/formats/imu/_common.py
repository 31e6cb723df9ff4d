"""What the IMU readers share: streamed text lines, checked numbers and quaternions,
counter unwrapping, merging one-file-per-sensor exports onto one time base.

Every problem becomes ONE :class:`~imupose.errors.InputFileError` naming the file, the
line (or sample) and the field; nothing here lets a numpy or codec traceback through.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from os import PathLike
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError

from ._rotations import UNIT_TOLERANCE

MAX_LINE_BYTES = 1 << 20  # no export writes a line of 1 MiB; a binary blob might


def _show(values) -> str:
    """Numbers for a message: ``[0.5, nan, 0.25, 1]``, six significant digits."""
    return "[" + ", ".join(f"{float(v):.6g}" for v in values) + "]"


def article(what: str) -> str:
    """``"a"``/``"an"`` + ``what`` by sound: "an MVNX file", "an Xsens export", "a Movella"."""
    word = what.split(" ", 1)[0]
    spelled = word.isupper() or word.startswith("X")  # initialisms and "ex-sens"
    vowel_sound = word[:1].lower() in "aeiou" or (spelled and word[:1] in "FHLMNRSX")
    return f"an {what}" if vowel_sound else f"a {what}"


def check_regular_file(path: str | PathLike, what: str) -> Path:
    """``path`` as a Path if it is an existing regular file, else one InputFileError."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputFileError(p, "file", f"an existing {what}", "no such file") from None
    except OSError as e:
        raise InputFileError(p, "file", f"a readable {what}", e.strerror or str(e)) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputFileError(p, "file", article(what), "a directory")
    if not stat.S_ISREG(st.st_mode):  # a FIFO would block, /dev/zero never ends
        raise InputFileError(p, "file", f"a regular {what}", "a special file")
    if st.st_size == 0:
        raise InputFileError(p, "file", article(what), "an empty file")
    return p


def iter_lines(path: Path, what: str) -> Iterator[tuple[int, str]]:
    """``(line number from 1, text without the newline)`` of a UTF-8 text file, streamed.

    A NUL byte, undecodable bytes or a line over :data:`MAX_LINE_BYTES` (a binary file) is
    an InputFileError naming the line.
    """
    try:
        f = open(path, "rb")
    except OSError as e:
        raise InputFileError(path, "file", f"a readable {what}", e.strerror or str(e)) from None
    with f:
        lineno = 0
        while True:
            raw = f.readline(MAX_LINE_BYTES + 1)
            if not raw:
                return
            lineno += 1
            if len(raw) > MAX_LINE_BYTES:
                raise InputFileError(path, f"line {lineno}", f"{article(what)} (text lines)",
                                     f"a line over {MAX_LINE_BYTES} bytes (a binary file?)")
            if b"\0" in raw:
                raise InputFileError(path, f"line {lineno}", f"{article(what)} (text)",
                                     "a NUL byte (a binary file)")
            try:
                text = raw.decode("utf-8-sig" if lineno == 1 else "utf-8")
            except UnicodeDecodeError as e:
                raise InputFileError(path, f"line {lineno}", f"{article(what)} in UTF-8 text",
                                     f"an undecodable byte at column {e.start + 1}") from None
            yield lineno, text.rstrip("\r\n")


def parse_number(path, where: str, field: str, text: str) -> float:
    """A cell as float: an empty cell or ``NaN`` is NaN (no value); ``inf`` and words are
    errors naming ``where`` (``"line 12"``) and the column."""
    t = text.strip()
    if not t:
        return float("nan")
    try:
        v = float(t)
    except ValueError:
        raise InputFileError(path, f"{where}, column {field!r}", "a number", repr(t[:40])) from None
    if np.isinf(v):
        raise InputFileError(path, f"{where}, column {field!r}", "a finite number (or NaN)", t)
    return v


def checked_quat(path, where: str, field: str, q: np.ndarray) -> np.ndarray:
    """A ``(4,)`` quaternion read from a file, normalised; all-NaN (or all-zero: MVN's "no
    reading") gives all-NaN. Partly NaN, infinite or far from unit norm is an error."""
    q = np.asarray(q, dtype=np.float64)
    nan = np.isnan(q)
    if nan.all() or (not nan.any() and not q.any()):
        return np.full(4, np.nan)
    if nan.any():
        raise InputFileError(path, f"{where}, {field}", "4 numbers or no reading (all NaN)",
                             _show(q))
    if not np.isfinite(q).all():
        raise InputFileError(path, f"{where}, {field}", "a finite quaternion", _show(q))
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise InputFileError(path, f"{where}, {field}", "a unit quaternion w x y z",
                             f"norm {norm:.6g}")
    return q / norm


def check_quats(path, field: str, q: np.ndarray, where_of, inplace: bool = False,
                block: int = 1 << 16) -> np.ndarray:
    """Vectorised :func:`checked_quat` over ``(N, 4)``; ``where_of(i)`` names row ``i``.

    Works block by block (and in place with ``inplace``), so that checking a long
    recording needs no temporaries the size of the recording.
    """
    q = np.asarray(q, dtype=np.float64) if inplace else np.array(q, dtype=np.float64)
    for b0 in range(0, len(q), block):
        qb = q[b0:b0 + block]  # a view: written in place
        nan = np.isnan(qb)
        missing = nan.all(-1) | (~nan.any(-1) & ~qb.any(-1))
        partial = nan.any(-1) & ~nan.all(-1)
        infinite = np.isinf(qb).any(-1)
        norm = np.linalg.norm(np.where(nan, 0.0, qb), axis=-1)
        off = ~missing & ~partial & ~infinite & (np.abs(norm - 1.0) > UNIT_TOLERANCE)
        for bad, expected in ((partial, "4 numbers or no reading (all NaN)"),
                              (infinite, "a finite quaternion"),
                              (off, "a unit quaternion w x y z")):
            if bad.any():
                i = int(np.argmax(bad))
                got = f"norm {norm[i]:.6g}" if expected.startswith("a unit") else _show(qb[i])
                raise InputFileError(path, f"{where_of(b0 + i)}, {field}", expected, got)
        qb[missing] = np.nan
        ok = ~missing
        qb[ok] /= norm[ok, None]
    return q


def unwrap_counter(path, values: np.ndarray, bits: int, field: str, where_of) -> np.ndarray:
    """Unwrap an unsigned ``bits``-bit counter (``SampleTimeFine``, ``PacketCounter``):
    a drop by more than half the range is a wrap-around; any other step that is not
    forward is a non-monotonic time stamp, an error naming the row (``where_of(i)``)."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) < 2:
        return v
    span = float(1 << bits)
    step = np.diff(v)
    wraps = step < -span / 2
    out = v + span * np.concatenate(([0], np.cumsum(wraps)))
    bad = np.diff(out) <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise InputFileError(path, f"{where_of(i)}, column {field!r}",
                             f"time stamps that increase (a {bits}-bit counter may wrap once "
                             "past its range)", f"{v[i - 1]:.0f} then {v[i]:.0f}")
    return out


def check_increasing(path, times: np.ndarray, field: str, where_of) -> None:
    """Error naming the first row whose time does not increase."""
    bad = np.diff(times) <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise InputFileError(path, f"{where_of(i)}, {field}", "strictly increasing time stamps",
                             f"{float(times[i - 1])!r} then {float(times[i])!r}")


def merge_streams(source, names: list[str], times: list[np.ndarray], quats: list[np.ndarray],
                  rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """One sensor per stream -> a common time base.

    Instants of all streams closer than a quarter sample period are one instant (its time:
    the mean of theirs); a sensor with no sample at an instant reads NaN there.

    Args:
        names: ``S`` sensor names (for messages); times: ``S`` arrays ``(N_s,)`` increasing
            seconds; quats: ``S`` arrays ``(N_s, 4)``; rate_hz: the nominal rate.
    Returns:
        times ``(T,)`` and quaternions ``(T, S, 4)`` (NaN where a sensor has no sample).
    """
    if len(times) == 1:
        return times[0], quats[0][:, None, :]
    allt = np.concatenate(times)
    order = np.argsort(allt, kind="stable")
    sorted_t = allt[order]
    new = np.concatenate(([True], np.diff(sorted_t) > 0.25 / rate_hz))
    cluster_sorted = np.cumsum(new) - 1
    cluster = np.empty_like(cluster_sorted)
    cluster[order] = cluster_sorted
    T = int(cluster_sorted[-1]) + 1
    counts = np.bincount(cluster_sorted, minlength=T)
    merged_t = np.bincount(cluster_sorted, weights=sorted_t, minlength=T) / counts
    out = np.full((T, len(names), 4), np.nan)
    start = 0
    for s, (t, q) in enumerate(zip(times, quats)):
        c = cluster[start:start + len(t)]
        start += len(t)
        if len(np.unique(c)) != len(c):
            i = int(np.argmax(np.diff(c) == 0))
            raise InputFileError(source, f"sensor {names[s]!r}, samples {i} and {i + 1}",
                                 f"one sample per instant at {rate_hz:g} Hz (the sensors' "
                                 "clocks must agree to a quarter of a sample)",
                                 f"times {t[i]!r} and {t[i + 1]!r}")
        out[c, s] = q
    return merged_t, out


def median_rate(times: np.ndarray) -> float | None:
    """The rate of the median time step, or None for fewer than two samples."""
    if len(times) < 2:
        return None
    return float(1.0 / np.median(np.diff(times)))


def recording_rate(path, declared: str | None, field: str, times: np.ndarray,
                   single: str) -> float:
    """The rate a file declares in ``field`` (text ``declared``; None: not declared), else
    the median time step's; one :class:`InputFileError` for a declared rate that is not a
    number > 0, or for no rate at all (``single``: what a one-sample file lacks)."""
    if declared is not None:
        try:
            rate = float(declared)
        except ValueError:
            rate = float("nan")
        if not (np.isfinite(rate) and rate > 0):
            raise InputFileError(path, field, "a rate > 0 Hz", declared)
        return rate
    rate = median_rate(times)
    if rate is None:
        raise InputFileError(path, field, single, "none")
    return rate


def files_of(paths, suffixes: tuple[str, ...], what: str) -> list[Path]:
    """A folder (its files ending in ``suffixes``, sorted) or files -> a list of files."""
    items = [paths] if isinstance(paths, (str, PathLike)) else list(paths)
    if not items:
        raise InputFileError(None, "input", f"at least one {what}", "nothing")
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir()
                           if f.is_file() and f.suffix.lower() in suffixes
                           and not f.name.startswith("."))
            if not found:
                raise InputFileError(p, "folder", f"{what}s ({', '.join(suffixes)})", "none")
            out += found
        else:
            out.append(p)
    return out
