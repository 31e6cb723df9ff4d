r"""Xsens MVN ``.mvnx`` (XML), streamed: segment ``orientation`` or sensor ``sensorOrientation``.

Layout (MVNX 4, as MVN Analyze exports it; the namespace
``http://www.xsens.com/mvn/mvnx`` is optional here)::

    <mvnx version="4">
      <subject frameRate="60" segmentCount="23" ...>
        <segments><segment label="Pelvis" id="1">...</segment> ...</segments>
        <sensors><sensor label="Pelvis"/> ...</sensors>
        <frames segmentCount="23" sensorCount="17">
          <frame time="0" type="identity">...</frame>      calibration poses (identity,
          <frame time="0" type="tpose">...</frame>         tpose, tpose-isb, npose): skipped
          <frame time="0" index="0" ms="..." type="normal">
            <orientation>q0 q1 q2 q3 ...</orientation>      4 per segment, w x y z
            <sensorOrientation>q0 q1 q2 q3 ...</sensorOrientation>   4 per sensor
            ...
          </frame> ...

``time`` is milliseconds from the start of the recording (the IMU clock); a sensor that has
no reading writes ``0 0 0 0`` (NaN here). Orientations are segment (or sensor) to the MVN
global frame (z up, x magnetic north unless the heading was reset: ``"NWU"``). Some
exports are only the ``<frames>`` element (no labels): the standard 23 segments are then
named in MVN order, other counts ``segment1..``/``sensor1..``.

Hostile input: a document type declaration (``<!DOCTYPE``, the only place entities can
be declared: "billion laughs", external entities) is refused before parsing, and the
stream is parsed element by element, each ``<frame>`` dropped once read, so memory does
not grow with the file's length beyond the output arrays.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from os import PathLike
from xml.sax.saxutils import quoteattr

import numpy as np

from imupose.errors import InputFileError, ShapeError
from imupose.io_safety import atomic_output

from ._common import check_quats, check_regular_file, recording_rate
from .recording import ImuRecording

WHAT = "MVNX file (Xsens MVN, .mvnx)"
NAMESPACE = "http://www.xsens.com/mvn/mvnx"
MVN_SEGMENTS_23 = (
    "Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head", "RightShoulder", "RightUpperArm",
    "RightForeArm", "RightHand", "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand",
    "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe", "LeftUpperLeg",
    "LeftLowerLeg", "LeftFoot", "LeftToe",
)
MVN_SENSORS_17 = (
    "Pelvis", "T8", "Head", "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand", "RightUpperLeg",
    "RightLowerLeg", "RightFoot", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot",
)
ELEMENT = {"sensors": "sensorOrientation", "segments": "orientation"}
_PROLOG_BYTES = 1 << 16


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def refuse_dtd(path, head: bytes) -> None:
    """Walk the XML prolog (declaration, comments, processing instructions) and refuse a
    document type declaration, the only place an entity can be declared."""
    if head.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise InputFileError(path, "line 1", "UTF-8 XML", "a UTF-16 byte order mark")
    i = 3 if head.startswith(b"\xef\xbb\xbf") else 0
    while True:
        while i < len(head) and head[i:i + 1] in b" \t\r\n":
            i += 1
        if head.startswith(b"<?", i):
            end, close = head.find(b"?>", i), 2
        elif head.startswith(b"<!--", i):
            end, close = head.find(b"-->", i + 4), 3
        elif head.startswith(b"<!", i):
            line = head.count(b"\n", 0, i) + 1
            raise InputFileError(path, f"line {line}", "an MVNX document without a document "
                                 "type declaration (entities are refused: XML bombs, "
                                 "external files)", repr(head[i:i + 20].decode("latin-1")))
        else:
            if i >= len(head) and len(head) >= _PROLOG_BYTES:
                raise InputFileError(path, "prolog", f"the root element within "
                                     f"{_PROLOG_BYTES} bytes", "more")
            if i < len(head) and head[i:i + 1] != b"<":
                line = head.count(b"\n", 0, i) + 1
                raise InputFileError(path, f"line {line}", "an XML document (<mvnx>)",
                                     repr(head[i:i + 20].decode("latin-1")))
            return
        if end < 0:
            raise InputFileError(path, "prolog", "a complete XML declaration or comment",
                                 "end of data")
        i = end + close


def count_normal_frames(f, chunk: int = 1 << 20) -> int:
    """How many ``type="normal"`` strings the file holds: a capacity hint (exact for MVN's
    exports), so that the samples go straight into one array of the final size."""
    pattern = b'type="normal"'
    count, tail = 0, b""
    while True:
        block = f.read(chunk)
        if not block:
            return count
        data = tail + block
        count += data.count(pattern)
        # keep a partial match at the end for the next block, never a whole one twice
        tail = data[-(len(pattern) - 1):]


class _Chunks:
    """``(n, S, 4)`` samples of a stream: a first chunk of the hinted size, further chunks
    of ``size`` if the hint was short. With an exact hint nothing is ever copied (peak: the
    output); otherwise one concatenation at the end (peak: twice the output)."""

    def __init__(self, width: int, hint: int = 0, size: int = 4096) -> None:
        self.width, self.size = width, size
        self.chunks: list[np.ndarray] = []
        self.n = 0
        self.next_size = max(int(hint), 1)
        self.free = 0

    def add(self, row: np.ndarray) -> None:
        if self.free == 0:
            self.chunks.append(np.empty((self.next_size, self.width, 4)))
            self.free, self.next_size = self.next_size, self.size
        self.chunks[-1][len(self.chunks[-1]) - self.free] = row
        self.free -= 1
        self.n += 1

    def array(self) -> np.ndarray:
        if len(self.chunks) == 1 and self.free <= max(16, self.n // 10):
            out = self.chunks[0][:self.n]
        else:
            out = np.concatenate(self.chunks)[:self.n]
        self.chunks = []
        return out


def read_mvnx(path: str | PathLike, source: str = "auto") -> ImuRecording:
    """Read an MVNX file's ``type="normal"`` frames as one recording.

    Args:
        source: ``"sensors"`` (``sensorOrientation``, the IMUs), ``"segments"``
            (``orientation``, MVN's body segments) or ``"auto"``: sensors if the file has
            them, else segments.
    Raises:
        InputFileError: naming the line or the frame and the element: a DTD, malformed or
            truncated XML, a root other than ``<mvnx>``/``<frames>``, a frame with the wrong
            number of values, a bad number or quaternion, time that does not increase, no
            frames.
    """
    if source not in ("auto", "sensors", "segments"):
        raise ShapeError(f"source: expected auto, sensors or segments, got {source!r}")
    path = check_regular_file(path, WHAT)
    try:
        f = open(path, "rb")
    except OSError as e:
        raise InputFileError(path, "file", f"a readable {WHAT}", e.strerror or str(e)) from None
    with f:
        refuse_dtd(path, f.read(_PROLOG_BYTES))
        f.seek(0)
        hint = count_normal_frames(f)
        f.seek(0)
        try:
            return _parse(path, f, source, hint)
        except ET.ParseError as e:
            line, col = e.position
            raise InputFileError(path, f"line {line}, column {col + 1}",
                                 "well-formed MVNX XML", str(e).split(":")[0]) from None


def _parse(path, f, source: str, hint: int = 0) -> ImuRecording:
    labels: dict[str, list[str]] = {"segments": [], "sensors": []}
    counts: dict[str, int] = {}
    subject: dict[str, str] = {}
    chosen: str | None = None if source == "auto" else source
    buf: _Chunks | None = None
    times: list[float] = []
    skipped: dict[str, int] = {}
    parents: list[ET.Element] = []
    root_seen = False
    for event, elem in ET.iterparse(f, events=("start", "end")):
        tag = _local(elem.tag)
        if event == "start":
            if not root_seen:
                root_seen = True
                if tag not in ("mvnx", "frames"):
                    raise InputFileError(path, f"root element <{tag}>",
                                         "an MVNX document (<mvnx> or <frames>)", tag)
            if tag == "subject":
                subject = dict(elem.attrib)
            elif tag == "frames":
                for key, name in (("segmentCount", "segments"), ("sensorCount", "sensors")):
                    if key in elem.attrib:
                        counts[name] = _int_attr(path, "<frames>", key, elem.get(key))
            parents.append(elem)
            continue
        parents.pop()
        parent = _local(parents[-1].tag) if parents else ""
        if tag in ("segment", "sensor") and parent == tag + "s":
            labels[tag + "s"].append(elem.get("label", f"{tag}{len(labels[tag + 's']) + 1}"))
        if tag != "frame":
            if parent == "frame" or tag in ("segment", "sensor"):
                continue  # its frame (or the label lists) still needs it
            elem.clear()
            continue
        ftype = elem.get("type", "normal")
        k = len(times)
        if ftype != "normal":
            skipped[ftype] = skipped.get(ftype, 0) + 1
        else:
            texts = {_local(c.tag): c.text or "" for c in elem}
            if chosen is None:
                chosen = "sensors" if "sensorOrientation" in texts else "segments"
            names = _names(labels, counts, chosen)
            if buf is None:
                _check_names(path, names, chosen)
                buf = _Chunks(len(names), hint)
            where = f"frame {k} (index {elem.get('index', '?')!s})"
            text = texts.get(ELEMENT[chosen])
            if text is None:
                raise InputFileError(path, f"{where}, <{ELEMENT[chosen]}>",
                                     f"the {chosen}' orientations in every normal frame",
                                     "no such element")
            try:
                vals = np.array(text.split(), dtype=np.float64)
            except ValueError:
                raise InputFileError(path, f"{where}, <{ELEMENT[chosen]}>", "numbers",
                                     repr(text.strip()[:60])) from None
            if vals.size != 4 * len(names):
                raise InputFileError(path, f"{where}, <{ELEMENT[chosen]}>",
                                     f"{4 * len(names)} values (4 per {chosen[:-1]}, "
                                     f"{len(names)} {chosen})", f"{vals.size} values")
            buf.add(vals.reshape(len(names), 4))
            times.append(_time_ms(path, where, elem, subject))
        elem.clear()
        if parents:
            parents[-1].remove(elem)  # keep memory flat: nothing holds the frame any more
    if buf is None or chosen is None:
        raise InputFileError(path, "<frames>", "at least one frame of type 'normal'", "none")
    names = _names(labels, counts, chosen)
    t = np.array(times) / 1000.0
    bad = np.diff(t) <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise InputFileError(path, f"frame {i}, attribute 'time'",
                             "times (ms) that increase frame to frame",
                             f"{times[i - 1]!r} then {times[i]!r}")
    S = len(names)
    # Normal frames are numbered from 0 in file order (MVN's own 'index' counts the same way).
    q = check_quats(path, f"<{ELEMENT[chosen]}>", buf.array().reshape(-1, 4),
                    lambda i: f"frame {i // S}, {chosen[:-1]} {names[i % S]!r}", inplace=True)
    rate = recording_rate(path, subject.get("frameRate"), "<subject>, attribute 'frameRate'", t,
                          "a rate for a one-frame file")
    meta = {"element": ELEMENT[chosen], "frame": "MVN global: z up, x magnetic north unless "
            "the heading was reset"}
    meta.update({f"skipped {k} frames": str(v) for k, v in skipped.items()})
    for key in ("label", "recDate", "configuration", "processingQuality"):
        if key in subject:
            meta[f"subject {key}"] = subject[key]
    if not labels[chosen]:
        meta["labels"] = "none in the file: " + ("standard MVN order" if names in
                                                 (MVN_SEGMENTS_23,) else "numbered")
    return ImuRecording(times_s=t, sensors=tuple(names), quat_wxyz=q.reshape(len(t), S, 4),
                        rate_hz=rate, frame="NWU", source=str(path), format="mvnx",
                        metadata=meta)


def _int_attr(path, where: str, key: str, value) -> int:
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = -1
    if n < 0:
        raise InputFileError(path, f"{where}, attribute {key!r}", "a count >= 0", value)
    return n


def _names(labels, counts, chosen: str) -> tuple[str, ...]:
    if labels[chosen]:
        return tuple(labels[chosen])
    n = counts.get(chosen, 0)
    if chosen == "segments" and n == 23:
        return MVN_SEGMENTS_23
    return tuple(f"{chosen[:-1]}{i + 1}" for i in range(n))


def _check_names(path, names: tuple[str, ...], chosen: str) -> None:
    if not names:
        raise InputFileError(path, f"<{chosen}>", f"a <{chosen}> label list or a "
                             f"{chosen[:-1]}Count on <frames>", "neither")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputFileError(path, f"<{chosen}>", f"distinct {chosen[:-1]} labels",
                             f"repeated {dup}")


def _time_ms(path, where: str, elem, subject) -> float:
    value = elem.get("time")
    if value is None:  # fall back to index / frameRate
        try:
            return 1000.0 * int(elem.get("index")) / float(subject["frameRate"])
        except (TypeError, ValueError, KeyError, ZeroDivisionError):
            raise InputFileError(path, where, "a 'time' attribute (ms), or 'index' and the "
                                 "subject's 'frameRate'", "neither") from None
    try:
        ms = float(value)
    except ValueError:
        ms = float("nan")
    if not np.isfinite(ms):
        raise InputFileError(path, f"{where}, attribute 'time'", "milliseconds", repr(value))
    return ms



def write_mvnx(path: str | PathLike, sensors: ImuRecording | None = None,
               segments: ImuRecording | None = None) -> None:
    """Write an MVNX 4 file (streamed, atomic) with ``sensorOrientation`` from ``sensors``
    and/or ``orientation`` from ``segments`` (same instants), plus an ``identity``
    calibration frame as MVN writes one. Missing readings (NaN) are written ``0 0 0 0``."""
    recs = [r for r in (sensors, segments) if r is not None]
    if not recs:
        raise ShapeError("write_mvnx: expected sensors and/or segments recordings, got none")
    base = recs[0]
    for r in recs[1:]:
        if r.times_s.shape != base.times_s.shape or np.abs(r.times_s - base.times_s).max() > 0:
            raise ShapeError("write_mvnx: sensors and segments must share their instants")
    ms = base.times_s * 1000.0
    seg = segments.sensors if segments is not None else ()
    sen = sensors.sensors if sensors is not None else ()
    with atomic_output(path, "w") as f:
        f.write('<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n'
                f'<mvnx version="4" xmlns="{NAMESPACE}">\n'
                '<mvn version="imupose" build="formats.imu.mvnx"/>\n'
                "<comment>Written by imupose</comment>\n"
                f'<subject label="imupose" frameRate={quoteattr(repr(base.rate_hz))} '
                f'segmentCount="{len(seg)}" sensorCount="{len(sen)}">\n')
        f.write("<segments>\n" + "".join(f"<segment label={quoteattr(n)} id=\"{i + 1}\"/>\n"
                                         for i, n in enumerate(seg)) + "</segments>\n")
        f.write("<sensors>\n" + "".join(f"<sensor label={quoteattr(n)}/>\n" for n in sen)
                + "</sensors>\n")
        f.write(f'<frames segmentCount="{len(seg)}" sensorCount="{len(sen)}">\n')
        if seg:
            f.write('<frame time="0" index="" type="identity"><orientation>'
                    + " ".join(["1 0 0 0"] * len(seg)) + "</orientation></frame>\n")
        qs = {"orientation": None if segments is None else segments.quat_wxyz,
              "sensorOrientation": None if sensors is None else sensors.quat_wxyz}
        for k in range(base.num_samples):
            f.write(f'<frame time={quoteattr(repr(float(ms[k])))} index="{k}" type="normal">')
            for element, q in qs.items():
                if q is not None:
                    row = np.nan_to_num(q[k], nan=0.0).ravel().tolist()
                    f.write(f"<{element}>{' '.join(map(repr, row))}</{element}>")
            f.write("</frame>\n")
        f.write("</frames>\n</subject>\n</mvnx>\n")
