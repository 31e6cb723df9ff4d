"""The one JSON reader of imupose: every file read as JSON goes through :func:`load_json`.

Python's ``json`` module recurses once per nesting level, so a file of 100 000 ``[``
ends in a ``RecursionError`` traceback (or, with a raised recursion limit, a crash).
:func:`parse_json` therefore measures the nesting depth first (outside strings, without
recursion) and refuses anything deeper than :data:`MAX_JSON_DEPTH`; files larger than
:data:`MAX_JSON_BYTES` are refused before they are read. Every failure is one
:class:`~imupose.errors.InputFileError` naming the file, where, and what was expected.
Non-standard ``NaN`` / ``Infinity`` literals are accepted (an IMU file marks missing
readings so); readers check finiteness where it matters.
"""

from __future__ import annotations

import json
import os
import re
import stat
from os import PathLike

import numpy as np

from imupose.errors import InputFileError

# Deepest nesting accepted: imupose's formats nest at most 5 levels (a Panoptic
# calibration, an IMU file's (T, L, 3) list); raise the constant to read deeper files.
MAX_JSON_DEPTH = 64
# Largest JSON file read (an IMU file of 100 000 frames x 8 limbs is about 50 MB).
MAX_JSON_BYTES = 512 << 20

_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_OPEN = (ord("["), ord("{"))
_CLOSE = (ord("]"), ord("}"))


def nesting_depth(text: str) -> int:
    """Deepest ``[``/``{`` nesting of JSON ``text`` (brackets inside strings ignored)."""
    outside = _STRING.sub('""', text).encode("utf-8", errors="replace")
    codes = np.frombuffer(outside, dtype=np.uint8)
    opens = np.isin(codes, _OPEN)
    closes = np.isin(codes, _CLOSE)
    where = np.flatnonzero(opens | closes)
    if where.size == 0:
        return 0
    steps = np.where(opens[where], 1, -1)
    return int(np.cumsum(steps).max(initial=0))


def parse_json(text: str, path: str | PathLike | None = None, what: str = "JSON"):
    """``json.loads(text)`` with the depth bound; errors name ``path``."""
    depth = nesting_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise InputFileError(path, "nesting", f"{what} nested at most {MAX_JSON_DEPTH} levels "
                             "deep (imupose.jsonio.MAX_JSON_DEPTH)", f"{depth} levels")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputFileError(path, f"line {e.lineno} column {e.colno}", f"valid {what}",
                             e.msg) from None
    except RecursionError:  # cannot happen below MAX_JSON_DEPTH; kept as a last guard
        raise InputFileError(path, "nesting", f"{what} nested a few levels deep",
                             "too deep to parse") from None
    except ValueError as e:  # e.g. an integer literal of more than 4300 digits
        raise InputFileError(path, "contents", f"valid {what}", str(e)[:80]) from None


def read_text(path: str | PathLike, what: str = "file", max_bytes: int | None = None) -> str:
    """The UTF-8 text of ``path``; missing, unreadable, oversized or non-UTF-8 files are
    one InputFileError (``what`` names the expected file, e.g. ``"calibration file"``)."""
    limit = MAX_JSON_BYTES if max_bytes is None else max_bytes
    try:
        st = os.stat(path)
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(21, "Is a directory", os.fspath(path))
        if not stat.S_ISREG(st.st_mode):  # a FIFO would block, /dev/zero never ends
            raise InputFileError(path, "file", f"a regular {what}", "a special file")
        size = st.st_size
        if size > limit:
            raise InputFileError(path, "file", f"a {what} of at most {limit} bytes",
                                 f"{size} bytes")
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise InputFileError(path, "file", f"an existing {what}", "no such file") from None
    except IsADirectoryError:
        raise InputFileError(path, "file", f"a {what}", "a directory") from None
    except OSError as e:
        raise InputFileError(path, "file", f"a readable {what}", e.strerror or str(e)) from None
    if len(data) > limit:  # it grew while we read it
        raise InputFileError(path, "file", f"a {what} of at most {limit} bytes", "more")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputFileError(path, "file", "UTF-8 text", f"undecodable byte at {e.start}") from None


def load_json(path: str | PathLike, what: str = "JSON file"):
    """Read and parse the JSON file ``path`` (size and depth bounded, module doc)."""
    return parse_json(read_text(path, what), path, "JSON")
