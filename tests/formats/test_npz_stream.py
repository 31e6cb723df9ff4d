"""The streaming npz writers: same arrays as np.savez, atomic, never over an input."""

import os

import numpy as np
import pytest

from imupose.errors import ImuposeError
from imupose.formats.npz_stream import FrameArraysWriter, NpzStreamWriter
from imupose.io_safety import TEMP_PREFIX, OutputError, command_inputs


def _arrays(n=7):
    rng = np.random.default_rng(0)
    return {"poses": rng.normal(size=(n, 3, 2)), "ids": np.arange(n, dtype=np.int64) * 3,
            "mask": rng.random((n, 2)) > 0.5, "name": np.array("h36m17"),
            "pair": np.array([["a", "bb"]])}


def _blocks(a, sizes):
    s = 0
    for n in sizes:
        yield a[s:s + n]
        s += n


@pytest.mark.parametrize("compress", [False, True])
def test_stream_writer_reads_back_like_savez(tmp_path, compress):
    arrays = _arrays()
    out = tmp_path / "out.npz"
    with NpzStreamWriter(out, compress=compress) as w:
        w.add_rows("poses", arrays["poses"].shape, np.float64, _blocks(arrays["poses"], [3, 0, 4]))
        w.add_rows("ids", (7,), np.int64, [arrays["ids"]])
        w.add("mask", arrays["mask"])
        w.add("name", arrays["name"])
        w.add("pair", arrays["pair"])
    with np.load(out, allow_pickle=False) as f:
        assert sorted(f.files) == sorted(arrays)
        for k, v in arrays.items():
            assert f[k].dtype == v.dtype and np.array_equal(f[k], v)
    assert not [p for p in os.listdir(tmp_path) if p.startswith(TEMP_PREFIX)]


@pytest.mark.parametrize("compress", [False, True])
def test_frame_writer_interleaved_appends(tmp_path, compress):
    arrays = _arrays(10)
    out = tmp_path / "out.npz"
    with FrameArraysWriter(out, 10, compress=compress) as w:
        for s in range(0, 10, 4):
            w.append(poses=arrays["poses"][s:s + 4], ids=arrays["ids"][s:s + 4])
            w.append(mask=arrays["mask"][s:s + 4])
        w.add("name", arrays["name"])
    with np.load(out, allow_pickle=False) as f:
        assert f.files[-1] == "name"  # non-frame keys at the end
        for k in ("poses", "ids", "mask", "name"):
            assert np.array_equal(f[k], arrays[k])
    assert os.listdir(tmp_path) == ["out.npz"]  # spools removed


def test_frame_writer_short_rows_abandon_the_write(tmp_path):
    out = tmp_path / "out.npz"
    out.write_bytes(b"old")
    with pytest.raises(ImuposeError, match="5 frames appended, 6 declared"):
        with FrameArraysWriter(out, 6) as w:
            w.append(x=np.zeros((5, 2)))
    assert out.read_bytes() == b"old" and os.listdir(tmp_path) == ["out.npz"]


def test_bad_blocks_are_refused(tmp_path):
    out = tmp_path / "out.npz"
    with pytest.raises(ImuposeError, match="row blocks of shape"):
        with FrameArraysWriter(out, 4) as w:
            w.append(x=np.zeros((2, 3)))
            w.append(x=np.zeros((2, 4)))
    with pytest.raises(ImuposeError, match="more than"):
        with NpzStreamWriter(out) as w:
            w.add_rows("x", (2, 1), np.float64, [np.zeros((3, 1))])
    with pytest.raises(ImuposeError, match="expected float64 rows"):
        with NpzStreamWriter(out) as w:
            w.add_rows("x", (2,), np.float64, [np.array(["a", "b"])])
    with pytest.raises(ImuposeError, match="Python objects"):
        with NpzStreamWriter(out) as w:
            w.add("x", np.array([{}], dtype=object))
    assert not out.exists() and os.listdir(tmp_path) == []


def test_never_over_an_input(tmp_path):
    inp = tmp_path / "in.npz"
    inp.write_bytes(b"input")
    with command_inputs(inp), pytest.raises(OutputError, match="input"):
        with FrameArraysWriter(inp, 1) as w:
            w.append(x=np.zeros((1,)))
    with pytest.raises(OutputError, match="input"):
        with NpzStreamWriter(inp, inputs=[inp]) as w:
            w.add("x", np.zeros(1))
    assert inp.read_bytes() == b"input"


def test_symlink_output_replaces_its_target(tmp_path):
    target = tmp_path / "real.npz"
    target.write_bytes(b"old")
    link = tmp_path / "link.npz"
    link.symlink_to(target)
    with FrameArraysWriter(link, 2) as w:
        w.append(x=np.ones((2, 1)))
    assert link.is_symlink()
    with np.load(target) as f:
        assert np.array_equal(f["x"], np.ones((2, 1)))
