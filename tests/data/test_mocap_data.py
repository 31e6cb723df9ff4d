"""The shipped CMU clips (data/mocap/cmu, .bvh.xz) and the one rule that finds them."""

from __future__ import annotations

import gzip
import hashlib
import lzma
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from imupose.errors import ImuposeError, InputFileError
from imupose.formats.bvh import load_motion, read_bvh
from imupose.synthetic import mocap
from imupose.synthetic.splits import TEST_CLIPS, TRAIN_CLIPS

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "data" / "mocap" / "cmu"
DEMO_CLIP = mocap.package_demo_dir() / "002_03.bvh"  # byte-identical to the shipped one


def test_shipped_copy_holds_every_split_clip_losslessly():
    assert mocap.shipped_mocap_dir() == SHIPPED
    sums = dict(line.split()[::-1] for line in (SHIPPED / "SHA256SUMS").read_text().splitlines())
    files = mocap.clip_files(SHIPPED)
    assert sorted(files) == sorted(TRAIN_CLIPS + TEST_CLIPS)
    for clip, path in files.items():
        assert path.name == f"{clip}.bvh.xz"
        digest = hashlib.sha256(lzma.decompress(path.read_bytes())).hexdigest()
        assert digest == sums[f"{clip}.bvh"], clip


def test_rule_explicit_then_environment_then_shipped(tmp_path, monkeypatch):
    monkeypatch.delenv(mocap.ENV_VAR, raising=False)
    assert mocap.resolve_mocap_dir() == SHIPPED
    monkeypatch.setenv(mocap.ENV_VAR, str(tmp_path))
    assert mocap.resolve_mocap_dir() == tmp_path
    assert mocap.resolve_mocap_dir(SHIPPED) == SHIPPED  # the option beats the variable
    monkeypatch.setenv(mocap.ENV_VAR, "")
    assert mocap.resolve_mocap_dir() == SHIPPED  # empty = unset
    monkeypatch.setenv(mocap.ENV_VAR, str(tmp_path / "absent"))
    with pytest.raises(ImuposeError, match=r"absent.*IMUPOSE_MOCAP_DIR.*not a directory"):
        mocap.resolve_mocap_dir()


def test_without_a_shipped_copy_the_error_says_what_to_do(monkeypatch):
    monkeypatch.delenv(mocap.ENV_VAR, raising=False)
    monkeypatch.setattr(mocap, "shipped_mocap_dir", lambda: None)  # as in a wheel install
    with pytest.raises(ImuposeError, match="IMUPOSE_MOCAP_DIR.*data/mocap/cmu"):
        mocap.clip_file("002_01")


def test_clip_lookup_prefers_plain_then_xz_then_gz(tmp_path):
    text = DEMO_CLIP.read_bytes()
    (tmp_path / "002_03.bvh.gz").write_bytes(gzip.compress(text))
    assert mocap.clip_file("002_03", tmp_path).name == "002_03.bvh.gz"
    (tmp_path / "002_03.bvh.xz").write_bytes(lzma.compress(text))
    assert mocap.clip_file("002_03", tmp_path).name == "002_03.bvh.xz"
    (tmp_path / "002_03.bvh").write_bytes(text)
    assert mocap.clip_file("002_03", tmp_path).name == "002_03.bvh"
    assert list(mocap.clip_files(tmp_path).values()) == [tmp_path / "002_03.bvh"]
    assert mocap.clip_name(tmp_path / "002_03.bvh.xz") == "002_03"
    with pytest.raises(ImuposeError, match=r"'999_99'.*holds 1 clips: 002_03"):
        mocap.clip_file("999_99", tmp_path)


def test_compressed_clips_read_exactly_like_the_plain_file(tmp_path):
    text = DEMO_CLIP.read_bytes()
    plain = load_motion(DEMO_CLIP)
    for name, data in (("a.bvh.xz", lzma.compress(text)), ("a.bvh.gz", gzip.compress(text))):
        (tmp_path / name).write_bytes(data)
        m = load_motion(tmp_path / name)
        np.testing.assert_array_equal(m.joints, plain.joints)
        np.testing.assert_array_equal(m.bone_rotations, plain.bone_rotations)
    shipped = load_motion(SHIPPED / "002_03.bvh.xz")  # the shipped copy of the same clip
    np.testing.assert_array_equal(shipped.joints, plain.joints)


def test_hostile_compressed_files_name_the_file(tmp_path):
    good = lzma.compress(DEMO_CLIP.read_bytes())
    (tmp_path / "cut.bvh.xz").write_bytes(good[: len(good) // 2])
    with pytest.raises(InputFileError, match=r"cut\.bvh\.xz: file: expected a readable "
                                             r"xz-compressed BVH file"):
        read_bvh(tmp_path / "cut.bvh.xz")
    (tmp_path / "plain.bvh.gz").write_bytes(DEMO_CLIP.read_bytes())  # not gzip at all
    with pytest.raises(InputFileError, match=r"plain\.bvh\.gz: file: expected a readable "
                                             r"gzip-compressed BVH file"):
        read_bvh(tmp_path / "plain.bvh.gz")
    # A small file that expands beyond the cap is refused before it is parsed.
    (tmp_path / "bomb.bvh.xz").write_bytes(lzma.compress(b"HIERARCHY\n" + b" " * 5_000_000))
    from imupose.formats.bvh import read_clip_text

    with pytest.raises(InputFileError, match=r"bomb\.bvh\.xz.*at most 1000000 bytes"):
        read_clip_text(tmp_path / "bomb.bvh.xz", max_bytes=1_000_000)


def test_shipped_limb_length_prior_is_reproduced_from_the_shipped_clips(tmp_path):
    out = tmp_path / "limb_lengths.json"
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "make_limb_lengths.py"),
                        "--out", str(out)], capture_output=True, text=True, cwd=tmp_path,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    shipped = REPO / "src" / "imupose" / "assets" / "limb_lengths_train.json"
    assert out.read_text() == shipped.read_text()
