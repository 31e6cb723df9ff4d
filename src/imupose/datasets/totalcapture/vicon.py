r"""Total Capture Vicon ground truth: ``gt_skel_gbl_pos.txt``.

Format (as in the release and read by the TotalCapture-Toolbox ``parse_vicon_gt_pos``)::

    Hips<TAB>Spine<TAB>...<TAB>LeftFoot<TAB>          header: the 21 joint names
    x y z<TAB>x y z<TAB>...                            one line per frame, 3 values per joint

Positions are in inches in the Vicon (tracking) frame, Y up; imupose converts them to
millimetres (``x_mm = 25.4 x_inch``). Blank lines at the end of the file are allowed.
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError
from imupose.jsonio import read_text
from imupose.skeleton import TOTALCAPTURE16, Skeleton

from .names import INCH_MM, TOTALCAPTURE16_FROM_VICON, VICON_JOINTS


@dataclass
class ViconPositions:
    """Vicon joint positions of one sequence.

    Attributes:
        path: the file read.
        joint_names: the header's joint names, in file order.
        positions_mm: ``(F, J, 3)`` float64 world (tracking frame) positions, mm.
    """

    path: str
    joint_names: tuple[str, ...]
    positions_mm: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.positions_mm.shape[0])

    def to_skeleton(self, skeleton: Skeleton = TOTALCAPTURE16) -> np.ndarray:
        """``(F, 16, 3)`` mm positions in ``totalcapture16`` joint order."""
        if skeleton.name != TOTALCAPTURE16.name:
            raise InputFileError(
                self.path, "skeleton", "'totalcapture16' (the Vicon joint map)", skeleton.name
            )
        index = {n: i for i, n in enumerate(self.joint_names)}
        cols = [index[TOTALCAPTURE16_FROM_VICON[j]] for j in skeleton.joint_names]
        return self.positions_mm[:, cols]


def read_vicon_positions(path: str | PathLike) -> ViconPositions:
    """Read ``gt_skel_gbl_pos.txt`` into millimetres.

    Raises:
        InputFileError: no header, a required joint missing from the header, a frame line
            whose value count is not ``3 x joints`` or that holds a non-number (the error
            names the line), or no frames.
    """
    path = Path(path)
    lines = read_text(path, "text file of joint names and positions").splitlines()
    if not lines or not lines[0].strip():
        raise InputFileError(path, "line 1", "a header of joint names", "an empty line")
    names = tuple(lines[0].split())
    missing = [n for n in VICON_JOINTS if n not in names]
    if missing:
        raise InputFileError(path, "line 1 (header)", f"the Vicon joints {VICON_JOINTS}",
                             f"no {missing}")
    if len(set(names)) != len(names):
        raise InputFileError(path, "line 1 (header)", "unique joint names", names)
    width = 3 * len(names)
    rows: list[np.ndarray] = []
    end = len(lines)
    while end > 1 and not lines[end - 1].strip():
        end -= 1
    for k in range(1, end):
        words = lines[k].split()
        if len(words) != width:
            raise InputFileError(
                path, f"line {k + 1}", f"{width} values (x y z for {len(names)} joints)",
                f"{len(words)}"
            )
        try:
            rows.append(np.array(words, dtype=np.float64))
        except ValueError:
            raise InputFileError(path, f"line {k + 1}", "numbers", lines[k][:60]) from None
    if not rows:
        raise InputFileError(path, "line 2", "at least one frame of positions", "end of file")
    positions = np.stack(rows).reshape(len(rows), len(names), 3) * INCH_MM  # (F, J, 3)
    return ViconPositions(str(path), names, positions)
