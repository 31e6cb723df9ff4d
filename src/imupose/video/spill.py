r"""Disk-backed frame arrays for long videos: bounded memory whatever the recording length.

:class:`FrameSpill` keeps one array per frame (e.g. one view's heatmaps ``(J, h, w)``)
in an anonymous temporary file: frames are appended as they are computed and read back
as contiguous blocks ``(n, *frame_shape)``. The file is unlinked at once
(:func:`tempfile.TemporaryFile`), so the operating system frees it when the process ends,
also after a ``SIGKILL``: a killed run leaves nothing behind. Reads and writes are plain
``pread``/``write`` system calls, not a memory map, so the file's pages are page cache
and never count in the process's resident memory.

(The outputs that grow chunk by chunk are written by
:class:`imupose.formats.npz_stream.FrameArraysWriter`.)

:func:`trim_heap` hands freed heap memory back to the system between chunks. glibc's
``malloc`` raises its mmap threshold each time a large block is freed, so after the first
chunk the chunk-sized arrays come from the heap, and the heap, fragmented by the small
arrays kept between chunks, is not given back: without a trim the resident memory crept
up by ~17 kB a frame on 3,000-frame videos although the live arrays did not
(``benchmarks/video_memory.py``).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from imupose.errors import ImuposeError, ShapeError


def _spill_error(where: str | None, e: OSError) -> ImuposeError:
    folder = where or tempfile.gettempdir()
    return ImuposeError(f"{folder}: cannot write the temporary frame data there "
                        f"({e.strerror or e}); free some space or choose another folder")


def trim_heap() -> None:
    """``malloc_trim(0)`` where the C library has it (glibc); a no-op elsewhere."""
    global _TRIM
    if _TRIM is None:
        _TRIM = False
        try:
            import ctypes

            _TRIM = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):
            pass
    if _TRIM:
        _TRIM(0)


_TRIM = None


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
