r"""Disk-backed frame arrays for long videos: bounded memory whatever the recording length.

:class:`FrameSpill` keeps one array per frame (e.g. one view's heatmaps ``(J, h, w)``)
in an anonymous temporary file: frames are appended as they are computed and read back
as contiguous blocks ``(n, *frame_shape)``. The file is unlinked at once
(:func:`tempfile.TemporaryFile`), so the operating system frees it when the process ends,
also after a ``SIGKILL``: a killed run leaves nothing behind. Reads and writes are plain
``pread``/``write`` system calls, not a memory map, so the file's pages are page cache
and never count in the process's resident memory.

:class:`NpzStream` writes an ``.npz`` whose per-frame keys grow chunk by chunk: each such
key goes to a temporary file of raw rows, and :meth:`NpzStream.commit` assembles the
archive (``.npy`` members with the final shapes, copied 16 MiB at a time) through
:func:`imupose.io_safety.atomic_output` -- the output appears complete or not at all, and
a kill before the commit leaves the previous file untouched. ``np.load`` reads the result
like any ``np.savez`` archive.
"""

from __future__ import annotations

import os
import tempfile
import zipfile

import numpy as np

from imupose.errors import ImuposeError, ShapeError

COPY_BYTES = 16 << 20


def _spill_error(where: str | None, e: OSError) -> ImuposeError:
    folder = where or tempfile.gettempdir()
    return ImuposeError(f"{folder}: cannot write the temporary frame data there "
                        f"({e.strerror or e}); free some space or choose another folder")


class FrameSpill:
    """Per-frame arrays of one shape and dtype on disk (module doc).

    Args:
        frame_shape: the shape of one frame's array, e.g. ``(J, h, w)``.
        dtype: their dtype.
        folder: where the anonymous file lives (default: the system's temporary folder).
    """

    def __init__(self, frame_shape: tuple[int, ...], dtype=np.float32,
                 folder: str | os.PathLike | None = None) -> None:
        self.frame_shape = tuple(int(s) for s in frame_shape)
        self.dtype = np.dtype(dtype)
        self.folder = None if folder is None else os.fspath(folder)
        self.frame_bytes = int(np.prod(self.frame_shape, dtype=np.int64)) * self.dtype.itemsize
        try:
            self._file = tempfile.TemporaryFile(dir=self.folder)
        except OSError as e:
            raise _spill_error(self.folder, e) from None
        self._n = 0

    def __len__(self) -> int:
        return self._n

    @property
    def shape(self) -> tuple[int, ...]:
        return (self._n, *self.frame_shape)

    def append(self, block: np.ndarray) -> None:
        """Append ``(n, *frame_shape)`` frames (or one ``frame_shape`` array)."""
        a = np.ascontiguousarray(block, dtype=self.dtype)
        if a.shape == self.frame_shape:
            a = a[None]
        if a.shape[1:] != self.frame_shape:
            raise ShapeError(f"FrameSpill: expected frames of shape {self.frame_shape}, got "
                             f"{a.shape[1:]}")
        view = memoryview(a.reshape(-1).view(np.uint8))
        fd = self._file.fileno()
        try:
            os.lseek(fd, 0, os.SEEK_END)
            while len(view):
                view = view[os.write(fd, view):]
        except OSError as e:
            raise _spill_error(self.folder, e) from None
        self._n += len(a)

    def read(self, start: int, stop: int) -> np.ndarray:
        """Frames ``start .. stop-1`` as a new ``(stop - start, *frame_shape)`` array."""
        if not 0 <= start <= stop <= self._n:
            raise IndexError(f"FrameSpill: frames {start}..{stop} of {self._n}")
        buf = bytearray((stop - start) * self.frame_bytes)
        got, fd = 0, self._file.fileno()
        while got < len(buf):
            n = os.preadv(fd, [memoryview(buf)[got:]], start * self.frame_bytes + got)
            if n <= 0:
                raise ImuposeError("FrameSpill: the temporary file is shorter than written")
            got += n
        return np.frombuffer(buf, dtype=self.dtype).reshape(stop - start, *self.frame_shape)

    def __getitem__(self, index) -> np.ndarray:
        """``spill[a:b]`` (step 1) like an array's rows."""
        if not isinstance(index, slice) or index.step not in (None, 1):
            raise TypeError("FrameSpill supports contiguous slices only")
        start, stop, _ = index.indices(self._n)
        return self.read(start, max(start, stop))

    def close(self) -> None:
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class NpzStream:
    """An ``.npz`` written chunk by chunk (module doc).

    :meth:`put` sets a key once (a whole array); :meth:`append` adds rows to the per-frame
    keys (every call must give the same keys, rows of one dtype and trailing shape);
    :meth:`commit` writes ``path`` atomically; :meth:`close` without commit drops it.
    """

    def __init__(self, path: str | os.PathLike, folder: str | os.PathLike | None = None
                 ) -> None:
        self.path = os.fspath(path)
        self.folder = folder
        self._fixed: dict[str, np.ndarray] = {}
        self._rows: dict[str, FrameSpill] = {}
        self._order: list[str] = []

    def put(self, **arrays) -> None:
        for k, v in arrays.items():
            if k in self._fixed or k in self._rows:
                raise ImuposeError(f"NpzStream: key {k!r} given twice")
            self._fixed[k] = np.asarray(v)
            self._order.append(k)

    def append(self, **arrays) -> None:
        if self._rows and set(arrays) != set(self._rows):
            raise ImuposeError(f"NpzStream: chunk keys {sorted(arrays)} differ from the first "
                               f"chunk's {sorted(self._rows)}")
        for k, v in arrays.items():
            v = np.asarray(v)
            if k not in self._rows:
                if k in self._fixed:
                    raise ImuposeError(f"NpzStream: key {k!r} given twice")
                if v.dtype.hasobject or v.ndim == 0:
                    raise ShapeError(f"NpzStream: per-frame key {k!r} must be a plain array "
                                     f"with a frame axis, got {v.dtype} {v.shape}")
                self._rows[k] = FrameSpill(v.shape[1:], v.dtype, self.folder)
                self._order.append(k)
            spill = self._rows[k]
            if v.dtype != spill.dtype:
                raise ShapeError(f"NpzStream: key {k!r} dtype {v.dtype}, earlier {spill.dtype}")
            spill.append(v)

    def drop(self, key: str) -> None:
        """Forget a key (e.g. a per-frame key that turned out to carry nothing)."""
        if key in self._rows:
            self._rows.pop(key).close()
        self._fixed.pop(key, None)
        if key in self._order:
            self._order.remove(key)

    def rows(self, key: str) -> FrameSpill:
        return self._rows[key]

    def commit(self) -> str:
        """Write the archive to ``path`` atomically; returns the path."""
        from imupose.io_safety import atomic_output

        with atomic_output(self.path, "wb") as f, \
                zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as z:
            for k in self._order:
                if k in self._fixed:
                    with z.open(k + ".npy", "w", force_zip64=True) as m:
                        np.lib.format.write_array(m, self._fixed[k], allow_pickle=False)
                    continue
                spill = self._rows[k]
                header = {"descr": np.lib.format.dtype_to_descr(spill.dtype),
                          "fortran_order": False, "shape": spill.shape}
                with z.open(k + ".npy", "w", force_zip64=True) as m:
                    np.lib.format.write_array_header_2_0(m, header) if \
                        len(str(header)) > 60000 else \
                        np.lib.format.write_array_header_1_0(m, header)
                    per = max(1, COPY_BYTES // max(spill.frame_bytes, 1))
                    for s in range(0, len(spill), per):
                        m.write(spill.read(s, min(len(spill), s + per)).tobytes())
        self.close()
        return self.path

    def close(self) -> None:
        for s in self._rows.values():
            s.close()
        self._rows.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
