"""A bundle ``.npz`` read frame chunk by frame chunk, in bounded memory: :func:`open_bundle`.

:func:`~imupose.formats.bundle.load_bundle` holds every frame at once (``heatmaps``
``(N, V, J, H, W)`` float32 is most of it). :class:`BundleReader` reads the small non-frame
keys (``skeleton``, the rig, ``imu_limbs``, ...) once and yields
:class:`~imupose.formats.bundle.Bundle` objects of consecutive frames::

    with open_bundle("long.npz") as reader:          # checks of the whole file, up front
        for start, chunk in reader.chunks(256):      # chunk: a validated Bundle, <= 256 frames
            ...

The frame keys (:data:`~imupose.formats.bundle.FRAME_KEYS`) are read from their zip
members' streams sequentially, one chunk of rows at a time: stored members (``np.savez``)
and deflated ones (``np.savez_compressed``) alike, without memory maps (mapped pages would
count in the resident memory). A member saved in Fortran order cannot be read by rows and
is read whole (its memory is then not bounded).

The same errors as ``load_bundle``: the file-level checks (not a zip, missing required
keys, ``.npy`` headers whose declared size disagrees with the bytes stored,
:func:`~imupose.formats.bundle.check_declared_sizes`) and every check that needs all frames
-- sizes N/V/J/H/W/L agreeing between keys -- run on the headers before any frame is read,
with ``load_bundle``'s messages; each chunk is a ``Bundle`` and so passes the value checks
of its constructor (NaN or negative heatmaps, non-unit limb directions, ...), the message
naming the file and the key (its counts are then those of the chunk). A member whose bytes
fail the zip CRC is found when its last chunk is read. No read limit
(``IMUPOSE_MAX_BUNDLE_GB``) applies: memory is one chunk.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError
from imupose.formats.bundle import (
    FRAME_KEYS,
    Bundle,
    _shape,
    _with_path,
    bundle_keys,
    check_declared_sizes,
)
from imupose.skeleton import SKELETONS, get_skeleton

__all__ = ["BundleReader", "open_bundle"]

# The frame-keyed shapes load_bundle checks, in its order (letters agree across keys).
_SHAPES = (
    ("heatmaps", ("N", "V", "J", "H", "W")), ("K", ("V", 3, 3)), ("dist", ("V", 5)),
    ("R", ("V", 3, 3)), ("t", ("V", 3)), ("heatmap_from_image", ("N", "V", 2, 3)),
    ("imu_limbs", ("L", 2)), ("limb_dirs", ("N", "L", 3)), ("joints_3d", ("N", "J", 3)),
    ("joints_2d", ("N", "V", "J", 2)), ("visibility", ("N", "V", "J")), ("frame_ids", ("N",)),
    ("image_size", ("V", 2)), ("camera_names", ("V",)),
)
_UNREADABLE = (ValueError, OSError, zipfile.BadZipFile, EOFError)
_PIECE = 8 * 2 ** 20  # bytes read at once into a chunk's buffer


class _Member:
    """One frame key's ``.npy`` member: its header, and a stream positioned at a row."""

    def __init__(self, archive: zipfile.ZipFile, key: str) -> None:
        self.key = key
        self._archive = archive
        self._info = archive.getinfo(f"{key}.npy")
        self._stream = None
        self.row = 0
        with archive.open(self._info) as f:
            version = np.lib.format.read_magic(f)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                    else np.lib.format.read_array_header_2_0)
            self.shape, self.fortran, self.dtype = read(f)
            self._data_start = f.tell()
        self.row_bytes = int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize
        self._whole = None

    def read_rows(self, start: int, stop: int) -> np.ndarray:
        """Rows ``[start, stop)`` (forward only, unless read whole)."""
        if self.fortran or not self.shape:
            if self._whole is None:
                with self._archive.open(self._info) as f:
                    self._whole = np.lib.format.read_array(f, allow_pickle=False)
            # a 0-d member has no rows: handed on whole, for the Bundle's shape check to refuse
            return self._whole if self._whole.ndim == 0 else self._whole[start:stop]
        if self._stream is None or start < self.row:
            if self._stream is not None:
                self._stream.close()
            self._stream = self._archive.open(self._info)
            self._stream.read(self._data_start)
            self.row = 0
        self._skip((start - self.row) * self.row_bytes)
        n = stop - start
        buf = bytearray(n * self.row_bytes)
        view, pos = memoryview(buf), 0
        while pos < len(buf):  # in pieces: zipfile's readinto copies from a bytes object
            got = self._stream.readinto(view[pos:pos + _PIECE])
            if not got:
                raise EOFError(f"{self.key}: member ends early")
            pos += got
        if stop == self.shape[0]:
            self._stream.read(1)  # reach the member's end: zipfile checks its CRC there
        self.row = stop
        return np.frombuffer(buf, self.dtype).reshape(n, *self.shape[1:])

    def _skip(self, nbytes: int) -> None:
        while nbytes > 0:
            got = len(self._stream.read(min(nbytes, _PIECE)))
            if not got:
                raise EOFError(f"{self.key}: member ends early")
            nbytes -= got

    def close(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None


class BundleReader:
    """An open bundle read by frame chunks (module doc); from :func:`open_bundle`.

    Attributes:
        path: the file.
        num_frames: ``N``, from the ``heatmaps`` header.
        static: the non-frame keys, as stored (skeleton, K, dist, R, t, ...).
        shapes: ``key -> shape`` of every frame key present, from the headers.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputFileError(self.path, "file", "an existing .npz bundle", "no such file")
        try:
            archive = np.load(self.path, allow_pickle=False)
        except Exception as e:  # the errors of load_bundle
            raise InputFileError(self.path, "file", "a .npz bundle (numpy.savez)",
                                 f"unreadable ({type(e).__name__})") from None
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise InputFileError(self.path, "file", "a .npz bundle (numpy.savez)",
                                 "a single .npy array")
        self._npz = archive
        self._members: dict[str, _Member] = {}
        try:
            self._open(archive)
        except BaseException:
            self.close()
            raise

    def _open(self, archive) -> None:
        path = self.path
        keys = bundle_keys(path, archive.files)
        check_declared_sizes(path, keys, max_bytes=2 ** 62)  # memory is one chunk
        self.static: dict[str, np.ndarray] = {}
        for key in keys:
            try:
                if key in FRAME_KEYS:
                    self._members[key] = _Member(archive.zip, key)
                else:
                    self.static[key] = archive[key]
            except _UNREADABLE as e:
                raise InputFileError(path, f"key {key!r}", "a plain (non-object) array",
                                     f"unreadable ({type(e).__name__})") from None
        for m in self._members.values():
            if m.dtype.hasobject:
                raise InputFileError(path, f"key {m.key!r}", "a plain (non-object) array",
                                     "unreadable (ValueError)")
        self.shapes = {k: tuple(m.shape) for k, m in self._members.items()}
        self._check_shapes()
        self.num_frames = int(self.shapes["heatmaps"][0])

    def _check_shapes(self) -> None:
        """load_bundle's size checks, from the headers (messages included)."""
        try:
            name = self.static["skeleton"]
            name = np.asarray(name)
            name = str(name.reshape(()).item()) if name.size == 1 and name.dtype.kind in "US" \
                else None
            if name is None or name not in SKELETONS:
                # the first frame's Bundle gives load_bundle's message for a bad skeleton
                self.read(0, 1)
                raise InputFileError(None, "key 'skeleton'", "a preset name", repr(name))
            skeleton = get_skeleton(name)
            sizes: dict[str, tuple[int, str]] = {
                "J": (skeleton.num_joints, f"skeleton {skeleton.name!r}")}
            arrays = {k: np.broadcast_to(np.zeros((), m.dtype), m.shape)  # no memory
                      for k, m in self._members.items()}
            arrays.update(self.static)
            if "limb_dirs" in arrays and "imu_limbs" not in arrays:
                arrays["imu_limbs"] = np.array(skeleton.imu_limbs, dtype=str).reshape(-1, 2)
            for key, want in _SHAPES:
                if key in arrays and np.asarray(arrays[key]).dtype.kind not in "OV":
                    _shape(key, np.asarray(arrays[key]), want, sizes)
                    if key == "heatmaps":
                        h = self.shapes["heatmaps"]
                        if h[0] == 0 or h[1] == 0 or h[3] < 2 or h[4] < 2:
                            raise InputFileError(None, "key 'heatmaps'",
                                                 "N >= 1 frames, V >= 1 views and H, W >= 2",
                                                 f"shape {h}")
        except InputFileError as e:
            if e.path is not None:
                raise
            raise _with_path(e, self.path) from None

    def chunk_starts(self, frames_per_chunk: int) -> range:
        """The first frame of each chunk of ``frames_per_chunk`` frames."""
        if isinstance(frames_per_chunk, bool) or int(frames_per_chunk) < 1:
            raise ValueError(f"frames_per_chunk: expected an integer >= 1, got "
                             f"{frames_per_chunk!r}")
        return range(0, self.num_frames, int(frames_per_chunk))

    def chunks(self, frames_per_chunk: int, select: Iterable[int] | None = None
               ) -> Iterator[tuple[int, Bundle]]:
        """Yield ``(start, bundle)``: validated bundles of ``frames_per_chunk`` consecutive
        frames (the last one shorter), in order; with ``select`` (chunk indices) only those
        chunks (the others are read past, which for deflated members means decompressed)."""
        wanted = None if select is None else set(select)
        F = int(frames_per_chunk)
        for index, start in enumerate(self.chunk_starts(F)):
            if wanted is not None and index not in wanted:
                continue
            yield start, self.read(start, min(start + F, self.num_frames))

    def read(self, start: int, stop: int) -> Bundle:
        """The validated bundle of frames ``[start, stop)``."""
        arrays = dict(self.static)
        for key, m in self._members.items():
            try:
                arrays[key] = m.read_rows(start, min(stop, m.shape[0] if m.shape else stop))
            except _UNREADABLE as e:
                raise InputFileError(self.path, f"key {key!r}", "a plain (non-object) array",
                                     f"unreadable ({type(e).__name__})") from None
        try:
            return Bundle(**arrays)
        except InputFileError as e:
            raise _with_path(e, self.path) from None

    def fingerprint(self) -> str:
        """SHA-256 (hex) of the zip directory: every member's name, CRC-32 and sizes (a
        change of any array's bytes changes it, without reading them)."""
        h = hashlib.sha256()
        for info in self._npz.zip.infolist():
            h.update(f"{info.filename}\0{info.CRC}\0{info.file_size}\0{info.compress_size}\n"
                     .encode())
        return h.hexdigest()

    def read_key(self, key: str) -> np.ndarray:
        """All ``N`` rows of frame key ``key``, as stored (for the small per-frame keys:
        ``frame_ids``, ``limb_dirs``; their values are checked chunk by chunk)."""
        m = _Member(self._npz.zip, key)
        try:
            return m.read_rows(0, m.shape[0] if m.shape else 0)
        except _UNREADABLE as e:
            raise InputFileError(self.path, f"key {key!r}", "a plain (non-object) array",
                                 f"unreadable ({type(e).__name__})") from None
        finally:
            m.close()

    def close(self) -> None:
        for m in self._members.values():
            m.close()
        self._npz.close()

    def __enter__(self) -> BundleReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_bundle(path: str | os.PathLike) -> BundleReader:
    """Open the bundle ``.npz`` at ``path`` for reading by frame chunks (module doc);
    raises :class:`~imupose.errors.InputFileError` on a file ``load_bundle`` refuses
    before reading frames."""
    return BundleReader(path)
