"""The rendered-videos manifest (imupose.formats.rendered) and the warning it lifts."""

from __future__ import annotations

import json

from imupose.formats.rendered import (
    RENDERED_MANIFEST,
    rendered_videos,
    write_rendered_manifest,
)


def test_manifest_names_exactly_its_videos(tmp_path):
    (tmp_path / "a.mp4").write_bytes(b"")
    write_rendered_manifest(tmp_path, [tmp_path / "a.mp4", "b.mp4"])
    other = tmp_path / "real"
    other.mkdir()
    assert rendered_videos([tmp_path / "a.mp4", tmp_path / "b.mp4", tmp_path / "c.mp4",
                            other / "a.mp4"]) == [True, True, False, False]
    doc = json.loads((tmp_path / RENDERED_MANIFEST).read_text())
    assert doc["format"] == "imupose-rendered-videos" and doc["videos"] == ["a.mp4", "b.mp4"]


def test_broken_or_foreign_manifest_names_nothing(tmp_path):
    # real footage keeps its warning: only a well-formed manifest can lift it
    manifest = tmp_path / RENDERED_MANIFEST
    for text in ("{not json", "[]", json.dumps({"format": "other", "version": 1,
                                                "videos": ["a.mp4"]}),
                 json.dumps({"format": "imupose-rendered-videos", "version": 2,
                             "videos": ["a.mp4"]}),
                 json.dumps({"format": "imupose-rendered-videos", "version": 1,
                             "videos": "a.mp4"}),
                 b"\xff\xfe\x00garbage"):
        if isinstance(text, bytes):
            manifest.write_bytes(text)
        else:
            manifest.write_text(text)
        assert rendered_videos([tmp_path / "a.mp4"]) == [False], text
    manifest.unlink()
    assert rendered_videos([tmp_path / "a.mp4"]) == [False]
