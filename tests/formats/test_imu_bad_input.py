"""Bad input, every reader: a truncated file, a wrong column count, time stamps that go
back, NaN / inf in a quaternion, an empty file, a binary file. Each is ONE InputFileError
naming the file and the place (line, or MVNX frame), never a traceback, never a result.

The good file is written by imupose's writer, then one thing in it is broken.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from imu_fixtures import random_recording, rate_of, write_one

from imupose.errors import InputFileError
from imupose.formats.imu import IMU_FORMATS, read_imu

CASES = ("truncated", "wrong column count", "time goes back", "inf in a quaternion",
         "partly NaN quaternion", "empty file", "binary file")


def _file_of(path):
    """The one file to break (the per-sensor formats write a folder)."""
    return sorted(path.iterdir())[0] if path.is_dir() else path


def _data_lines(fmt: str, lines: list[str]) -> list[int]:
    """Indices of the sample lines (one sensor, so one line per instant)."""
    if fmt == "csv":
        start = next(i for i, s in enumerate(lines) if s.startswith("time,")) + 1
    elif fmt in ("dot-csv", "mt-txt"):
        start = next(i for i, s in enumerate(lines) if s.startswith("PacketCounter")) + 1
    elif fmt == "sto":
        start = next(i for i, s in enumerate(lines) if s.startswith("time\t")) + 1
    else:
        raise AssertionError(fmt)
    return list(range(start, len(lines)))


def _delim(fmt: str) -> str:
    return "\t" if fmt in ("sto", "mt-txt") else ","


def _set_cell(fmt: str, line: str, col: int, value: str) -> str:
    d = _delim(fmt)
    cells = line.split(d)
    if fmt == "sto" and col >= 1:  # the quaternion cell 'w,x,y,z'
        parts = cells[1].split(",")
        parts[col - 1] = value
        cells[1] = ",".join(parts)
    else:
        cells[col] = value
    return d.join(cells)


TIME_COL = {"csv": 0, "dot-csv": 1, "mt-txt": 1, "sto": 0}
QUAT_COL = {"csv": 3, "dot-csv": 3, "mt-txt": 3, "sto": 2}  # the second component (x)


def _break_text(fmt: str, text: str, case: str) -> str:
    lines = text.splitlines()
    rows = _data_lines(fmt, lines)
    k = rows[10]
    if case == "truncated":  # cut in the middle of a sample line
        return "\n".join(lines[:k]) + "\n" + lines[k][: len(lines[k]) // 2]
    if case == "wrong column count":
        lines[k] = _delim(fmt).join(lines[k].split(_delim(fmt))[:-1])
    elif case == "time goes back":
        lines[k] = _set_cell(fmt, lines[k], TIME_COL[fmt],
                             lines[rows[2]].split(_delim(fmt))[TIME_COL[fmt]])
    elif case == "inf in a quaternion":
        lines[k] = _set_cell(fmt, lines[k], QUAT_COL[fmt], "inf")
    elif case == "partly NaN quaternion":
        lines[k] = _set_cell(fmt, lines[k], QUAT_COL[fmt], "nan")
    return "\n".join(lines) + "\n"


def _break_totalcapture(text: str, case: str) -> str:
    lines = text.splitlines()  # 'S<TAB>F', then per frame: index, one line per sensor (S=1)
    k = 1 + 2 * 10  # frame 11's index line
    if case == "truncated":
        return "\n".join(lines[:k + 1]) + "\n" + lines[k + 1][:20]
    if case == "wrong column count":
        lines[k + 1] = " ".join(lines[k + 1].split()[:-1])
    elif case == "time goes back":
        lines[k] = "3"
    elif case in ("inf in a quaternion", "partly NaN quaternion"):
        words = lines[k + 1].split()
        words[2] = "inf" if case.startswith("inf") else "nan"
        lines[k + 1] = words[0] + "\t" + " ".join(words[1:])
    return "\n".join(lines) + "\n"


def _break_mvnx(text: str, case: str) -> str:
    frames = [m.start() for m in re.finditer(r'<frame time=', text)]
    k = frames[10]
    if case == "truncated":
        return text[: k + 40]
    end = text.index("</frame>", k)
    frame = text[k:end]
    if case == "wrong column count":
        new = re.sub(r"(<sensorOrientation>\S+ \S+) \S+", r"\1", frame)
    elif case == "time goes back":
        new = re.sub(r'time="[^"]*"', 'time="0.0"', frame)
    else:
        bad = "inf" if case.startswith("inf") else "nan"
        new = re.sub(r"(<sensorOrientation>\S+) \S+", rf"\1 {bad}", frame)
    assert new != frame
    return text[:k] + new + text[end:]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("fmt", IMU_FORMATS)
def test_bad_input_is_one_clear_error(tmp_path, fmt, case):
    rec = random_recording(T=30, S=1, rate=rate_of(fmt))
    path = write_one(tmp_path, fmt, rec)
    f = _file_of(path)
    read_imu(path, format=fmt)  # the unbroken file reads
    if case == "empty file":
        f.write_bytes(b"")
    elif case == "binary file":
        f.write_bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    else:
        text = f.read_text()
        broken = (_break_mvnx(text, case) if fmt == "mvnx" else
                  _break_totalcapture(text, case) if fmt == "totalcapture" else
                  _break_text(fmt, text, case))
        assert broken != text
        f.write_text(broken)
    with pytest.raises(InputFileError) as e:
        read_imu(path, format=fmt)
    msg = str(e.value)
    assert str(f) in msg, msg  # the file
    if case != "empty file":
        # the place (the Total Capture parser reads the whole text first: a byte offset)
        assert re.search(r"line \d+|frame \d+|byte at \d+", msg), msg
    assert "\n" not in msg


def test_mvnx_refuses_entities_and_doctypes(tmp_path):
    bomb = ('<?xml version="1.0"?>\n<!DOCTYPE lolz [<!ENTITY lol "lol">'
            '<!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">]>\n'
            "<mvnx><subject>&lol2;</subject></mvnx>")
    external = ('<?xml version="1.0"?><!-- c --><!DOCTYPE m [<!ENTITY x SYSTEM '
                '"file:///etc/passwd">]><mvnx>&x;</mvnx>')
    for name, text in (("bomb.mvnx", bomb), ("xxe.mvnx", external)):
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(InputFileError, match=rf"{name}: line \d: expected an MVNX document "
                           "without a document type declaration"):
            read_imu(p)
    p = tmp_path / "undeclared.mvnx"
    p.write_text('<?xml version="1.0"?><mvnx><frames>&x;</frames></mvnx>')
    with pytest.raises(InputFileError, match=r"undeclared\.mvnx: line 1, column \d+: expected "
                       "well-formed MVNX XML"):
        read_imu(p)


def test_mvnx_of_another_xml_document(tmp_path):
    p = tmp_path / "other.mvnx"
    p.write_text('<?xml version="1.0"?><OpenSimDocument><x/></OpenSimDocument>')
    with pytest.raises(InputFileError, match="root element <OpenSimDocument>"):
        read_imu(p)


def test_per_sensor_exports_disagreeing(tmp_path):
    """Two DOT files of one sensor tag, and MT files of different declared rates."""
    rec = random_recording(T=20, S=2)
    path = write_one(tmp_path, "dot-csv", rec)
    a, b = sorted(path.iterdir())
    b.write_text(b.read_text().replace("DeviceTag:,R_UpLeg", "DeviceTag:,L_UpLeg"))
    with pytest.raises(InputFileError, match=r"DeviceTag: expected one file per sensor"):
        read_imu(path)
    path = write_one(tmp_path, "mt-txt", rec)
    a, b = sorted(path.iterdir())
    b.write_text(b.read_text().replace("Update Rate: 100.0Hz", "Update Rate: 60.0Hz"))
    with pytest.raises(InputFileError, match=r"Update Rate'?: expected the rate of the other"):
        read_imu(path)


def test_mt_counter_wraps_but_does_not_go_back(tmp_path):
    """PacketCounter-only MT file: 65535 -> 0 is the 16-bit wrap, 100 -> 50 is an error."""
    head = "// Update Rate: 100.0Hz\nPacketCounter\tQuat_q0\tQuat_q1\tQuat_q2\tQuat_q3\n"
    rows = [65534, 65535, 0, 1]
    p = tmp_path / "MT_x_00B1.txt"
    p.write_text(head + "".join(f"{c:05d}\t1\t0\t0\t0\n" for c in rows))
    rec = read_imu(p)
    assert np.allclose(np.diff(rec.times_s), 0.01)
    p.write_text(head + "".join(f"{c:05d}\t1\t0\t0\t0\n" for c in (100, 101, 50)))
    with pytest.raises(InputFileError, match=r"line 5, column 'PacketCounter': expected time "
                       "stamps that increase"):
        read_imu(p)
