"""One entry point for every calibration format imupose reads: :func:`read_calibration`.

:func:`read_calibration` gives the rig as one :class:`~imupose.geometry.rig.Rig` (camera
names kept), what the algorithms take; :func:`read_cameras` the same file as a list of
:class:`~imupose.geometry.camera.Camera` objects, with what a format's reader noted per
camera in ``Camera.extra`` (e.g. the assumed unit of a calibration TOML).

=============== ======================================== ==========================
format          file                                     reader
=============== ======================================== ==========================
``imupose-rig`` imupose's own rig JSON                   :func:`load_rig`
``h36m-json``   karfly's Human3.6M camera JSON           :func:`read_h36m_json`
``h36m-pkl``    H36M-Toolbox ``camera_data.pkl``         :func:`read_h36m_pkl`
``totalcapture`` Total Capture ``calibration.cal``       :func:`read_totalcapture_cal`
``qualisys``    Qualisys ``.qca.txt`` (XML)              :func:`read_qualisys_qca`
``panoptic``    CMU Panoptic ``calibration_*.json``      :func:`read_panoptic_json`
``calib-toml``  anipose / Pose2Sim / FreeMoCap TOML      :func:`read_calib_toml`
=============== ======================================== ==========================

Without ``format`` the file name decides (``.qca.txt``/``.qca``, ``.cal``, ``.pkl``,
``.toml``) and, for ``.json`` and other names, the content (its top-level keys, XML, TOML
camera tables or a text header).
"""

from __future__ import annotations

import inspect
from os import PathLike
from pathlib import Path

from imupose.errors import ImuposeError, InputFileError, ShapeError
from imupose.formats.calibration._checks import load_json, read_text
from imupose.formats.calibration.anipose_toml import looks_like_calib_toml, read_calib_toml
from imupose.formats.calibration.h36m import read_h36m_json, read_h36m_pkl
from imupose.formats.calibration.panoptic import read_panoptic_json
from imupose.formats.calibration.qualisys import read_qualisys_qca
from imupose.formats.calibration.rig_json import RIG_FORMAT, load_rig, save_rig
from imupose.formats.calibration.totalcapture import read_totalcapture_cal
from imupose.geometry.camera import Camera
from imupose.geometry.rig import Rig

READERS = {
    "imupose-rig": load_rig,
    "h36m-json": read_h36m_json,
    "h36m-pkl": read_h36m_pkl,
    "totalcapture": read_totalcapture_cal,
    "qualisys": read_qualisys_qca,
    "panoptic": read_panoptic_json,
    "calib-toml": read_calib_toml,
}

__all__ = ["READERS", "detect_format", "load_rig", "read_calibration", "read_cameras",
           "save_rig"]


def _json_format(path) -> str:
    doc = load_json(path)
    if isinstance(doc, dict):
        if doc.get("format") == RIG_FORMAT or ("format" in doc and "version" in doc):
            return "imupose-rig"  # a wrong format/version is then reported by load_rig
        if "intrinsics" in doc and "extrinsics" in doc:
            return "h36m-json"
        if isinstance(doc.get("cameras"), list):
            return "panoptic"
    raise InputFileError(
        path, "top level", "an imupose rig ('format': 'imupose-rig'), a Human3.6M camera JSON "
        "('intrinsics' + 'extrinsics') or a Panoptic calibration ('cameras' list)",
        f"keys {sorted(doc)[:6]}" if isinstance(doc, dict) else type(doc).__name__,
    )


def detect_format(path: str | PathLike) -> str:
    """The :data:`READERS` key for ``path``, from its name and, if needed, its content."""
    path = Path(path)
    name = path.name.lower()
    if name.endswith((".qca.txt", ".qca")):
        return "qualisys"
    if name.endswith(".cal"):
        return "totalcapture"
    if name.endswith(".pkl"):
        return "h36m-pkl"
    if name.endswith(".json"):
        return _json_format(path)
    if name.endswith(".toml"):
        return "calib-toml"
    text = read_text(path)
    head = text.lstrip()
    if head.startswith("<"):
        return "qualisys"
    if head.startswith("{"):
        return _json_format(path)
    if head.startswith(("[", "#")) and looks_like_calib_toml(text):
        return "calib-toml"
    first = head.splitlines()[0].split() if head else []
    if len(first) == 2 and all(p.isdigit() for p in first):
        return "totalcapture"
    raise InputFileError(path, "format", f"a calibration in one of {sorted(READERS)}",
                         "unrecognised name and content")


def read_calibration(path: str | PathLike, format: str | None = None, **kwargs) -> Rig:
    """Read any supported calibration file into a :class:`Rig` (names and image sizes
    kept, cameras in the file's order); arguments and errors as :func:`read_cameras`."""
    cameras = read_cameras(path, format, **kwargs)
    try:
        return Rig.from_cameras(cameras)
    except ShapeError as e:  # what a camera may hold but a rig may not (e.g. a 0x0 image)
        raise InputFileError(path, "cameras", "cameras that form a rig", str(e)) from None


def read_cameras(path: str | PathLike, format: str | None = None, **kwargs) -> list[Camera]:
    """Read any supported calibration file into a list of :class:`Camera`.

    Args:
        path: the calibration file.
        format: one of :data:`READERS` (detected from name/content when ``None``).
        **kwargs: options of that format's reader, e.g. ``subject="S9"`` (Human3.6M),
            ``camera_types="hd"`` (Panoptic), ``active_only`` (Qualisys), ``units``
            (calibration TOML: ``"m"``, ``"mm"`` or ``"auto"``).
    Raises:
        InputFileError: the file is missing, unrecognised or malformed.
    """
    fmt = detect_format(path) if format is None else format
    if fmt not in READERS:
        raise ImuposeError(f"calibration format {fmt!r}: expected one of {sorted(READERS)}")
    reader = READERS[fmt]
    accepted = set(inspect.signature(reader).parameters) - {"path"}
    unknown = sorted(set(kwargs) - accepted)
    if unknown:
        raise ImuposeError(f"calibration format {fmt!r} takes options {sorted(accepted)}, "
                           f"not {unknown}")
    return reader(path, **kwargs)
