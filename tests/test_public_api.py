"""The curated top-level API: every exported name resolves, lazily, without torch."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

import imupose

SRC = Path(__file__).resolve().parents[1] / "src"


def test_every_exported_name_resolves_to_its_module():
    for name in imupose.__all__:
        value = getattr(imupose, name)
        module = imupose._LAZY.get(name)
        if module is not None:  # the object of its home module, not a copy
            assert value is getattr(importlib.import_module(module), name), name
    assert len(set(imupose.__all__)) == len(imupose.__all__)
    assert set(imupose.__all__) <= set(dir(imupose))
    assert {"Bundle", "load_bundle", "save_bundle", "estimate", "OrientationFusion",
            "FusionConfig", "PSMConfig", "triangulate", "read_calibration", "SceneConfig",
            "build_synthetic_dataset", "run_demo", "DemoConfig", "load_model"} <= set(
        imupose.__all__)


def test_unknown_names_are_attribute_errors():
    with pytest.raises(AttributeError, match=r"module 'imupose' has no attribute 'Bundel'"):
        imupose.Bundel  # noqa: B018
    assert not hasattr(imupose, "_not_a_name")


def _fresh(code: str) -> str:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(SRC)}, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_import_imupose_is_cheap_and_lazy():
    out = _fresh("import sys, imupose\n"
                 "heavy = ('torch', 'cv2', 'scipy', 'matplotlib', 'imupose.pipelines',\n"
                 "         'imupose.formats', 'imupose.fusion')\n"
                 "print(sorted(m for m in heavy if m in sys.modules))\n"
                 "imupose.load_bundle\n"
                 "print('imupose.formats.bundle' in sys.modules)\n")
    assert out.split("\n")[:2] == ["[]", "True"]


def test_star_import_gives_the_api():
    out = _fresh("from imupose import *\n"
                 "print(Bundle.__name__, estimate.__module__, FusionConfig.__name__)\n")
    assert out.split() == ["Bundle", "imupose.pipelines.estimate", "FusionConfig"]
