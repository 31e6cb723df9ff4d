"""Writing an ``.npz`` in bounded memory: member by member, row block by row block.

``np.savez`` needs every array in memory at once; the frame-keyed arrays ``(N, ...)`` of
a long recording do not fit. These writers produce the same kind of file (``np.load``
reads it back: members ``KEY.npy`` in ``.npy`` format 1.0, or 2.0 when a header needs it,
C order, zip64, stored or with ``compress=True`` deflated) while holding one block of rows
at a time, and write atomically through :mod:`imupose.io_safety` (temporary file in the
output's folder, ``fsync``, ``os.replace``; never over an input of the command, the
symlink rule): after a kill the output is either the previous file or the complete new one.

The API, stable (``imupose estimate`` and ``imupose video`` both use it)::

    # members one after the other; each frame-keyed array from an iterable of row blocks
    with NpzStreamWriter(path, inputs=(bundle_path,)) as w:
        w.add_rows("poses_3d", (N, J, 3), np.float64, blocks)  # blocks (n_i, J, 3), sum n_i = N
        w.add("skeleton", np.array("h36m17"))                   # a whole (small) array

    # rows of several frame keys interleaved, as a chunked loop produces them
    with FrameArraysWriter(path, num_frames=N, inputs=(bundle_path,)) as w:
        for chunk in chunks:
            w.append(poses_3d=p, joints_2d=q)   # the next consecutive frames of each key
        w.add("method", np.array("psm"))         # a non-frame key (kept; written at the end)

:class:`FrameArraysWriter` spools each frame key to a hidden scratch file next to the
output (its ``.npy`` header declares the final ``N`` up front, then the rows are appended;
:func:`imupose.io_safety.scratch_path`, removed on exit and, after a SIGKILL, by the next
write in that folder), then copies the spools into the ``.npz`` in blocks: the disk holds
the data twice for a moment, memory one block. Each member's dtype and trailing shape are
those of its first block; later blocks must match (values cast with ``same_kind``). A
wrong block, too many or too few rows raise :class:`~imupose.errors.ImuposeError` and
abandon the write (the temporary and scratch files are removed, the old file is intact).
"""

from __future__ import annotations

import contextlib
import os
import zipfile
from collections.abc import Iterable

import numpy as np

from imupose.errors import ImuposeError
from imupose.io_safety import atomic_output, check_output, scratch_path

__all__ = ["BLOCK_BYTES", "FrameArraysWriter", "NpzStreamWriter", "write_npy_header"]

# Bytes of rows moved at once when copying a spool into the archive.
BLOCK_BYTES = 16 * 2 ** 20


def write_npy_header(f, shape: tuple[int, ...], dtype: np.dtype) -> None:
    """Write the ``.npy`` magic + header of a C-order array ``shape`` ``dtype`` to ``f``
    (format 1.0; 2.0 when the header does not fit 1.0's 64 KiB)."""
    dtype = np.dtype(dtype)
    if dtype.hasobject:
        raise ImuposeError(f"npz writer: dtype {dtype} holds Python objects (would need pickle)")
    d = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
         "shape": tuple(int(s) for s in shape)}
    try:
        np.lib.format.write_array_header_1_0(f, d)
    except ValueError:
        np.lib.format.write_array_header_2_0(f, d)


def _check_block(key: str, block, tail: tuple, dtype: np.dtype) -> np.ndarray:
    b = np.asarray(block)
    if b.ndim != len(tail) + 1 or b.shape[1:] != tail:
        raise ImuposeError(f"npz writer: key {key!r}: expected row blocks of shape (n, "
                           f"{', '.join(map(str, tail))}), got {b.shape}")
    if not np.can_cast(b.dtype, dtype, "same_kind"):
        raise ImuposeError(f"npz writer: key {key!r}: expected {dtype} rows, got {b.dtype}")
    return np.ascontiguousarray(b, dtype=dtype)


class NpzStreamWriter:
    """An ``.npz`` written member by member (module doc); use as a context manager.

    Args:
        path: the output file (exactly this name; no ``.npz`` is appended).
        inputs: input files of the command, never overwritten (besides those of
            :func:`imupose.io_safety.command_inputs`).
        compress: deflate the members (``np.savez_compressed``'s format).
    """

    def __init__(self, path: str | os.PathLike, inputs=(), compress: bool = False) -> None:
        self.path = path
        self._inputs = tuple(inputs)
        self._compression = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
        self._stack: contextlib.ExitStack | None = None
        self._zip: zipfile.ZipFile | None = None
        self._names: set[str] = set()

    def __enter__(self) -> NpzStreamWriter:
        stack = contextlib.ExitStack()
        try:
            f = stack.enter_context(atomic_output(self.path, "wb", self._inputs))
            self._zip = stack.enter_context(
                zipfile.ZipFile(f, "w", compression=self._compression, allowZip64=True))
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        return self

    def __exit__(self, *exc) -> bool:
        stack, self._stack, self._zip = self._stack, None, None
        return bool(stack.__exit__(*exc)) if stack is not None else False

    def _member(self, key: str):
        if self._zip is None:
            raise ImuposeError("npz writer: use it as a context manager (with ... as w:)")
        if not isinstance(key, str) or not key or key in self._names:
            raise ImuposeError(f"npz writer: key {key!r} is empty or already written")
        self._names.add(key)
        return self._zip.open(f"{key}.npy", "w", force_zip64=True)

    def add(self, key: str, array) -> None:
        """Write the whole ``array`` as member ``key`` (a plain array: no pickle)."""
        a = np.asanyarray(array)
        if a.dtype.hasobject:
            raise ImuposeError(f"npz writer: key {key!r}: dtype {a.dtype} holds Python objects")
        with self._member(key) as f:
            np.lib.format.write_array(f, np.asarray(a), allow_pickle=False)

    def add_rows(self, key: str, shape: tuple[int, ...], dtype, blocks: Iterable) -> None:
        """Write member ``key`` of ``shape`` ``(N, ...)`` and ``dtype`` from ``blocks``, an
        iterable of ``(n_i, ...)`` row blocks with ``sum n_i == N`` (consumed lazily)."""
        shape = tuple(int(s) for s in shape)
        dtype = np.dtype(dtype)
        if len(shape) < 1 or min(shape) < 0:
            raise ImuposeError(f"npz writer: key {key!r}: expected a shape (N, ...), got {shape}")
        rows = 0
        with self._member(key) as f:
            write_npy_header(f, shape, dtype)
            for block in blocks:
                b = _check_block(key, block, shape[1:], dtype)
                if rows + len(b) > shape[0]:
                    raise ImuposeError(f"npz writer: key {key!r}: more than the {shape[0]} "
                                       "rows declared")
                f.write(b.data if b.size else b"")
                rows += len(b)
        if rows != shape[0]:
            raise ImuposeError(f"npz writer: key {key!r}: {rows} rows written, "
                               f"{shape[0]} declared")


class FrameArraysWriter:
    """An ``.npz`` of ``num_frames`` frames whose frame keys grow by :meth:`append`
    (module doc); use as a context manager. Arguments as :class:`NpzStreamWriter`."""

    def __init__(self, path: str | os.PathLike, num_frames: int, inputs=(),
                 compress: bool = False) -> None:
        if isinstance(num_frames, bool) or int(num_frames) != num_frames or num_frames < 0:
            raise ImuposeError(f"npz writer: num_frames must be an integer >= 0, "
                               f"got {num_frames!r}")
        self.path = path
        self.num_frames = int(num_frames)
        self._inputs = tuple(inputs)
        self._compress = compress
        self._stack: contextlib.ExitStack | None = None
        self._spools: dict[str, dict] = {}  # key -> {path, file, tail, dtype, rows}
        self._static: dict[str, np.ndarray] = {}

    def __enter__(self) -> FrameArraysWriter:
        self._folder = check_output(self.path, self._inputs).parent  # refuse before any work
        self._stack = contextlib.ExitStack()
        return self

    def append(self, **rows) -> None:
        """Append the next rows of frame keys: ``key=(n, ...)`` arrays (``n`` may differ
        between keys of one call; each key's rows are consecutive frames)."""
        if self._stack is None:
            raise ImuposeError("npz writer: use it as a context manager (with ... as w:)")
        for key, block in rows.items():
            spool = self._spools.get(key)
            if spool is None:
                if key in self._static:
                    raise ImuposeError(f"npz writer: key {key!r} is already a non-frame key")
                b = np.asarray(block)
                if b.ndim < 1 or b.dtype.hasobject:
                    raise ImuposeError(f"npz writer: key {key!r}: expected plain (n, ...) "
                                       f"rows, got {b.dtype} {b.shape}")
                path = self._stack.enter_context(scratch_path(self._folder, f"{key}.npy"))
                f = self._stack.enter_context(open(path, "wb"))
                write_npy_header(f, (self.num_frames, *b.shape[1:]), b.dtype)
                spool = self._spools[key] = {"path": path, "file": f, "tail": b.shape[1:],
                                             "dtype": b.dtype, "rows": 0, "start": f.tell()}
            b = _check_block(key, block, spool["tail"], spool["dtype"])
            if spool["rows"] + len(b) > self.num_frames:
                raise ImuposeError(f"npz writer: key {key!r}: more than {self.num_frames} "
                                   "frames appended")
            spool["file"].write(b.data if b.size else b"")
            spool["rows"] += len(b)

    def add(self, key: str, array) -> None:
        """A non-frame key (kept in memory, written after the frame keys)."""
        if key in self._spools or key in self._static:
            raise ImuposeError(f"npz writer: key {key!r} is already written")
        self._static[key] = np.asarray(array)

    def _blocks(self, spool: dict):
        """The spooled rows of one key, read back :data:`BLOCK_BYTES` at a time (plain
        reads, not a memory map: mapped pages would count in the resident memory)."""
        row_bytes = int(np.prod(spool["tail"], dtype=np.int64)) * spool["dtype"].itemsize
        step = max(1, BLOCK_BYTES // max(row_bytes, 1))
        with open(spool["path"], "rb") as f:
            f.seek(spool["start"])
            for s in range(0, self.num_frames, step):
                n = min(step, self.num_frames - s)
                data = f.read(n * row_bytes)
                if len(data) != n * row_bytes:
                    raise ImuposeError(f"npz writer: spool of {spool['path'].name} is short")
                yield np.frombuffer(data, spool["dtype"]).reshape(n, *spool["tail"])

    def __exit__(self, exc_type, exc, tb) -> bool:
        stack, self._stack = self._stack, None
        if stack is None:
            return False
        with stack:  # removes the spools whatever happens
            if exc_type is not None:
                return False
            for key, spool in self._spools.items():
                spool["file"].flush()
                if spool["rows"] != self.num_frames:
                    raise ImuposeError(f"npz writer: key {key!r}: {spool['rows']} frames "
                                       f"appended, {self.num_frames} declared")
            with NpzStreamWriter(self.path, self._inputs, self._compress) as w:
                for key, spool in self._spools.items():
                    w.add_rows(key, (self.num_frames, *spool["tail"]), spool["dtype"],
                               self._blocks(spool))
                for key, value in self._static.items():
                    w.add(key, value)
        return False
