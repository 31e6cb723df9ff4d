"""Errors of the calibration algorithms: input that cannot support a calibration."""

from __future__ import annotations

from imupose.errors import ImuposeError


class CalibrationError(ImuposeError):
    """Not enough evidence for a calibration, e.g. the board never found in a camera, a
    camera that never shares a view with the others, or too few usable frames. The
    message names the camera and what is missing."""
