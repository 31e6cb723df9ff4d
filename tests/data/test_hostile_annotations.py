"""Issue 17c: dataset annotation pickles with hostile values fail with one InputFileError
naming the entry and key (never a TypeError / ValueError traceback)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from fixtures_h36m import h36m_entries

from imupose.datasets.h36m import read_h36m_frames
from imupose.errors import InputFileError


def _set(key, value):
    def change(entries):
        entries[0][key] = value
    return change


def _camera(key, value):
    def change(entries):
        entries[0]["camera"] = dict(entries[0]["camera"], **{key: value})
    return change


def _mixed_keys(entries):
    del entries[0]["camera_id"]
    entries[0][3] = "an int key next to str keys"


@pytest.mark.parametrize("change, message", [
    (_set("subject", "nine"), "entry 0 key 'subject': expected an integer, got 'nine'"),
    (_set("image_id", float("nan")), "entry 0 key 'image_id': expected an integer"),
    (_set("action", 2.5), "entry 0 key 'action': expected an integer, got 2.5"),
    (_mixed_keys, "a key 'camera_id'"),
    (_camera("R", "not a matrix"), "key 'camera'['R']: expected numbers"),
    (_camera("fx", np.zeros(0)), "one number each for fx, fy, cx, cy"),
    (_camera("T", np.full((3, 1), np.inf)), "key 'camera'['T']: expected finite numbers"),
    (_camera("fx", -1000.0), "key 'camera': expected a valid camera"),
    (_set("joints_2d", [[1, 2], [3]]), "entry 0 key 'joints_2d'"),
    (_set("center", 10**400), "entry 0 key 'center'"),
])
def test_h36m_annotation_values(tmp_path, change, message):
    entries, _ = h36m_entries(subjects=(9,), actions=(2,), num_frames=1)
    change(entries)
    p = tmp_path / "h36m_validation.pkl"
    p.write_bytes(pickle.dumps(entries))
    with pytest.raises(InputFileError) as e:
        read_h36m_frames(p, None)
    assert message in str(e.value) and str(e.value).startswith(str(p)), str(e.value)


def test_h36m_annotation_image_must_be_a_path(tmp_path):
    entries, _ = h36m_entries(subjects=(9,), actions=(2,), num_frames=1)
    entries[0]["image"] = 12
    p = tmp_path / "h36m_validation.pkl"
    p.write_bytes(pickle.dumps(entries))
    (tmp_path / "images").mkdir()
    with pytest.raises(InputFileError, match="entry 0 key 'image': expected an image path"):
        read_h36m_frames(p, tmp_path / "images")


def test_corrupt_pickles_are_one_error(tmp_path):
    entries, _ = h36m_entries(subjects=(9,), actions=(2,), num_frames=1)
    data = pickle.dumps(entries)
    p = tmp_path / "h36m_validation.pkl"
    for blob in (data[: len(data) // 2], b"\x80\x05\x95" + b"\xff" * 8 + data[11:],
                 b"not a pickle"):
        p.write_bytes(blob)
        with pytest.raises(InputFileError, match="expected a readable pickle"):
            read_h36m_frames(p, None)
