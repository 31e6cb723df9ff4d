"""The column tables of Xsens exports (MT Manager ``.txt``, Movella DOT ``.csv``):
free-form header lines, one line of column labels, then one row per sample.

Rows are split on the delimiter exactly (an MT Manager space-delimited export writes an
empty cell as nothing between two spaces), checked for the header's cell count, and only
the columns a reader asks for are parsed as numbers (empty or ``NaN`` = NaN).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError

from ._common import article, iter_lines, parse_number

MAX_HEADER_LINES = 200


@dataclass
class Table:
    """Attributes: columns (labels as written), data ``(N, len(wanted))`` float (NaN =
    empty), lines ``(N,)`` the line number of each row, header lines before the labels."""

    columns: list[str]
    wanted: list[str]
    data: np.ndarray
    lines: np.ndarray
    header: list[str]

    def col(self, name: str) -> np.ndarray:
        return self.data[:, self.wanted.index(name)]

    def where(self, i: int) -> str:
        return f"line {int(self.lines[i])}"


def detect_delimiter(label_line: str) -> str:
    for d in ("\t", ";", ","):
        if d in label_line:
            return d
    return " "


def read_table(path: Path, what: str, is_labels: Callable[[list[str]], bool],
               choose: Callable[[list[str]], list[str]], delimiter: str | None = None) -> Table:
    """Read a column table.

    Args:
        is_labels: given a line's cells (split on the detected delimiter, stripped), whether
            it is the line of column labels.
        choose: given the labels, the columns to parse as numbers.
        delimiter: force one (default: the labels line's tab, ``;``, ``,`` or space).
    Raises:
        InputFileError: no labels within :data:`MAX_HEADER_LINES` lines, a row with the
            wrong cell count, a cell that is not a number, no rows.
    """
    header: list[str] = []
    columns: list[str] | None = None
    delim = delimiter
    idx: list[int] = []
    wanted: list[str] = []
    rows: list[list[float]] = []
    lines: list[int] = []
    for lineno, line in iter_lines(path, what):
        if columns is None:
            d = delim or detect_delimiter(line)
            cells = [c.strip() for c in line.split(d)]
            if is_labels(cells):
                while cells and not cells[-1]:
                    cells.pop()
                columns, delim = cells, d
                wanted = choose(columns)
                idx = [columns.index(w) for w in wanted]
            elif lineno >= MAX_HEADER_LINES:
                raise InputFileError(path, f"lines 1-{lineno}",
                                     f"a line of column labels ({article(what)})", "none")
            else:
                header.append(line)
            continue
        if not line.strip():
            continue
        cells = line.split(delim)
        while len(cells) > len(columns) and not cells[-1].strip():
            cells.pop()  # trailing delimiters
        if len(cells) != len(columns):
            raise InputFileError(path, f"line {lineno}",
                                 f"{len(columns)} cells like the column labels", f"{len(cells)}")
        rows.append([parse_number(path, f"line {lineno}", columns[i], cells[i]) for i in idx])
        lines.append(lineno)
    if columns is None:
        raise InputFileError(path, "column labels", f"a line of column labels ({article(what)})",
                             "none")
    if not rows:
        raise InputFileError(path, "rows", "at least one sample after the column labels",
                             "none")
    return Table(columns=columns, wanted=wanted,
                 data=np.array(rows, dtype=np.float64).reshape(len(rows), len(wanted)),
                 lines=np.array(lines), header=header)


QUAT_MT = ("Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3")
QUAT_DOT = ("Quat_W", "Quat_X", "Quat_Y", "Quat_Z")
EULER_MT = ("Roll", "Pitch", "Yaw")
EULER_DOT = ("Euler_X", "Euler_Y", "Euler_Z")
# MT Manager labels the matrix column-major: Mat[1][1], Mat[2][1], Mat[3][1], Mat[1][2], ...
# Mat[i][j] is row i, column j of R (sensor to global); checked against Quat_q0..q3.
MATRIX = tuple(f"Mat[{i}][{j}]" for j in (1, 2, 3) for i in (1, 2, 3))


def orientation_columns(columns: list[str]) -> tuple[str, tuple[str, ...]]:
    """Which orientation the table holds: ``("quat"|"matrix"|"euler"|"none", labels)``;
    a quaternion is preferred (exact), then the matrix, then Euler angles."""
    for kind, labels in (("quat", QUAT_MT), ("quat", QUAT_DOT), ("matrix", MATRIX),
                         ("euler", EULER_MT), ("euler", EULER_DOT)):
        if all(c in columns for c in labels):
            return kind, labels
    return "none", ()


def table_quats(path: Path, table: Table, kind: str, labels: tuple[str, ...]) -> np.ndarray:
    """``(N, 4)`` checked sensor-to-global quaternions from the orientation columns
    (NaN rows: no reading); a bad value is an error naming the line and columns."""
    from ._common import _show, check_quats
    from ._rotations import euler_deg_to_quat, matrix_problem, matrix_to_quat

    n = len(table.lines)
    if kind == "none":
        return np.full((n, 4), np.nan)
    vals = np.stack([table.col(c) for c in labels], -1)  # (N, 4 | 9 | 3)
    if kind == "quat":
        return check_quats(path, ",".join(labels), vals, table.where)
    nan = np.isnan(vals)
    missing = nan.all(-1)
    partial = nan.any(-1) & ~missing
    if partial.any():
        i = int(np.argmax(partial))
        raise InputFileError(path, f"{table.where(i)}, {labels[0]}..{labels[-1]}",
                             "all orientation cells or none", _show(vals[i]))
    out = np.full((n, 4), np.nan)
    ok = ~missing
    if kind == "euler":
        out[ok] = euler_deg_to_quat(vals[ok, 0], vals[ok, 1], vals[ok, 2])
        return out
    R = vals.reshape(n, 3, 3).transpose(0, 2, 1)  # column-major labels -> R[i, j]
    for i in np.flatnonzero(ok):
        problem = matrix_problem(R[i])
        if problem:
            raise InputFileError(path, f"{table.where(i)}, Mat[i][j]", problem,
                                 np.round(R[i], 6).tolist())
    out[ok] = matrix_to_quat(R[ok])
    return out
