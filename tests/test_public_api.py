"""The curated top-level API: every exported name resolves, lazily, without torch."""

from __future__ import annotations

import ast
import functools
import importlib
import os
import re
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


# The public API (docs/design.md, "Public API"): the names a *face* lists in ``__all__``.
# Faces: ``imupose`` itself, every package's ``__init__.py`` and every top-level module
# ``imupose/<name>.py`` (its ``__all__``, else its top-level definitions without a leading
# underscore). Everything else (a name no face exports, a module inside a package, a name
# with a leading underscore) is private.
BENCHMARKS = SRC.parent / "benchmarks"


def _face_file(module: str) -> Path | None:
    parts = module.split(".")
    if parts[0] != "imupose" or any(p.startswith("_") for p in parts[1:]):
        return None
    path = SRC.joinpath(*parts)
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    if len(parts) == 2 and path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return None


def _faces() -> list[str]:
    packages = sorted(p.parent for p in (SRC / "imupose").rglob("__init__.py"))
    return [".".join(p.relative_to(SRC).parts) for p in packages]


def _bound_names(body: list[ast.stmt]) -> set[str]:
    names: set[str] = set()
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                names |= {n.id for n in ast.walk(target) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.If, ast.Try)):
            names |= _bound_names(node.body + node.orelse + getattr(node, "finalbody", []))
    return names


@functools.cache
def _public(module: str) -> frozenset[str] | None:
    """The public names of a face, read from its source (nothing is imported), or None when
    ``module`` is not a face."""
    path = _face_file(module)
    if path is None:
        return None
    if module == "imupose":
        return frozenset(imupose.__all__)
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:
        if (isinstance(node, ast.Assign) and len(node.targets) == 1
                and isinstance(node.targets[0], ast.Name) and node.targets[0].id == "__all__"):
            return frozenset(ast.literal_eval(node.value))
    if path.name == "__init__.py":
        return frozenset()  # a package face without __all__ exports nothing
    return frozenset(n for n in _bound_names(tree.body) if not n.startswith("_"))


def _nearest_face(module: str) -> str:
    while _face_file(module) is None:
        module = module.rsplit(".", 1)[0]
    return module


def _private_uses(tree: ast.AST, where) -> list[str]:
    """``file:line: what`` for every import of, or attribute read through, a private name."""
    problems: list[str] = []
    aliases: dict[str, str] = {}  # local name -> the face module it is bound to

    def check(module: str, name: str, line: int, text: str) -> None:
        if _face_file(f"{module}.{name}") is not None:
            return  # a face itself (``from imupose import synthetic``)
        public = _public(module)
        if public is None:
            face = _nearest_face(module)
            problems.append(f"{where(line)}: `{text}`: {module} is not a public face; import "
                            f"{name} from {face} (add it to its __all__ if it is missing)")
        elif name not in public:
            problems.append(f"{where(line)}: `{text}`: {name!r} is not in {module}.__all__ "
                            f"({_face_file(module).relative_to(SRC.parent)})")

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module.split(".")[0] == "imupose"):
            for alias in node.names:
                text = f"from {node.module} import {alias.name}"
                if alias.name != "*":
                    check(node.module, alias.name, node.lineno, text)
                if _face_file(f"{node.module}.{alias.name}") is not None:
                    aliases[alias.asname or alias.name] = f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] != "imupose":
                    continue
                if _face_file(alias.name) is None:
                    problems.append(f"{where(node.lineno)}: `import {alias.name}`: not a public "
                                    f"face; import from {_nearest_face(alias.name)}")
                elif alias.asname:
                    aliases[alias.asname] = alias.name
                else:
                    aliases["imupose"] = "imupose"

    def resolve(node: ast.expr) -> str | None:  # the face a dotted expression names, if any
        if isinstance(node, ast.Name):
            return aliases.get(node.id)
        if isinstance(node, ast.Attribute):
            base = resolve(node.value)
            if base is not None:
                if _face_file(f"{base}.{node.attr}") is not None:
                    return f"{base}.{node.attr}"
                check(base, node.attr, node.lineno, f"{ast.unparse(node)}")
        return None

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and not isinstance(node.value, ast.Attribute):
            resolve(node)
    return sorted(set(problems))


def _benchmark_problems(path: Path) -> list[str]:
    name = path.relative_to(SRC.parent)
    tree = ast.parse(path.read_text(encoding="utf-8"))
    problems = _private_uses(tree, lambda line: f"{name}:{line}")
    # Code the benchmark runs in a subprocess, as a string: checked the same way.
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and (
                "import imupose" in node.value or "from imupose" in node.value):
            try:
                inner = ast.parse(node.value)
            except SyntaxError:
                continue
            problems += _private_uses(
                inner, lambda line, at=node.lineno: f"{name}:{at + line - 1} (in a string)")
    return problems


def test_public_names_are_read_from_the_faces():
    assert _public("imupose.synthetic.splits") is None  # a module inside a package
    assert _public("imupose._batch") is None
    assert "TEST_CLIPS" in _public("imupose.synthetic")
    assert "mpjpe" in _public("imupose.metrics") and "np" not in _public("imupose.metrics")
    assert _public("imupose") == frozenset(imupose.__all__)
    bad = ast.parse("from imupose.synthetic.splits import TEST_CLIPS\n"
                    "import imupose.psm.api as api\n"
                    "from imupose.psm import _private\n"
                    "import imupose.synthetic as s\n"
                    "s._heatmap_sim = None\n"
                    "s.TEST_CLIPS\n"
                    "from imupose import synthetic\n"
                    "synthetic.scene.x\n")
    found = _private_uses(bad, lambda line: f"x.py:{line}")
    assert [p.split(":")[1] for p in found] == ["1", "2", "3", "5", "8"], found
    assert "import TEST_CLIPS from imupose.synthetic" in found[0]


def test_benchmarks_import_only_the_public_api():
    problems = [p for path in sorted(BENCHMARKS.glob("*.py")) for p in _benchmark_problems(path)]
    assert not problems, ("benchmarks must import only public names (docs/design.md, "
                          "'Public API'):\n" + "\n".join(problems))


# The one face name that hides its submodule, on purpose: ``imupose.geometry.triangulate`` is
# the function (``import imupose.geometry.triangulate as m`` gives the function, not the module).
HIDES_ITS_MODULE = {("imupose.geometry", "triangulate")}


@pytest.mark.parametrize("face", _faces())
def test_every_face_exports_what_it_lists(face):
    module = importlib.import_module(face)
    for name in getattr(module, "__all__", ()):
        value = getattr(module, name)
        submodule = SRC.joinpath(*face.split("."), name)
        if (face, name) not in HIDES_ITS_MODULE and (
                submodule.with_suffix(".py").is_file() or submodule.is_dir()):
            # a face's name must not hide a submodule (``import a.b as m`` would get it)
            assert value is importlib.import_module(f"{face}.{name}"), (face, name)


def test_design_doc_lists_the_faces_as_they_are():
    text = (SRC.parent / "docs" / "design.md").read_text(encoding="utf-8")
    section = text.split("### Public API", 1)[1].split("\n#", 1)[0]
    listed: dict[str, set[str]] = {}
    for item in section.split("\n- ")[1:]:
        face, _, names = item.partition(":")
        listed[face.strip("` ")] = set(re.findall(r"`([^`]+)`", names))
    actual = {face: set(_public(face)) for face in _faces() if _public(face)}
    assert listed == actual
