"""Path files: the one reader of the project's Bézier control-point files.

Shared by the robot side (the daemon, the tools) and the plant (which draws the path), so
it imports nothing of ours; the geometry built from the control points lives in
:mod:`controller.path`, which reads no files. Units metres::

    {"closed": true, "segments": [[[x0, y0], [x1, y1], [x2, y2], [x3, y3]], ...]}

or, chained, each segment's end point shared with the next segment's start::

    {"closed": false, "points": [[x, y], ...]}   # 3n + 1 points for n open segments
    {"closed": true,  "points": [[x, y], ...]}   # 3n points; the last segment ends at points[0]

The same keys at the top level of a TOML file (``closed = true``, ``segments = [...]``).
``closed`` is required, exactly one of ``segments``/``points`` must be given, and the
optional free-text keys ``name`` and ``description`` are ignored. Anything else is a
:class:`PathError`.

Rejected (:class:`PathError`, one line ``file: segment i: problem``, the offending segment
index in ``.segment``): malformed or too deeply nested JSON/TOML, wrong shapes, empty
lists, non-numbers, numbers too large for a float, non-finite numbers. :func:`load_path`
adds what :class:`controller.path.BezierPath` rejects (coordinates beyond its bound,
zero-length segments, cusps, gaps, reversals and corners at joints), still naming the file
and the segment.
"""

from __future__ import annotations

import json
import math
import reprlib
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from controller.path import BezierPath

__all__ = ["ControlPoints", "PathError", "load_path", "parse_path", "read_path"]

Point = tuple[float, float]
Segment = tuple[Point, Point, Point, Point]

_KEYS = {"closed", "segments", "points", "name", "description"}

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxstring, _REPR.maxother = 3, 5, 40, 40
_REPR.maxlong = 40


def _short(value: Any) -> str:
    """A bounded repr for messages: a deeply nested or huge value must not blow up."""
    return _REPR.repr(value)


class PathError(ValueError):
    """A path file that cannot be used, as one line: ``file: segment i: problem``.

    ``segment`` names the offending segment (None when the problem is not a segment's),
    ``file`` the path file (None for data not read from a file), ``detail`` the problem alone.
    """

    def __init__(
        self, message: str, segment: int | None = None, file: str | PathLike[str] | None = None
    ) -> None:
        where = "" if file is None else f"{file}: "
        if segment is not None:
            where += f"segment {segment}: "
        super().__init__(where + " ".join(str(message).split()))
        self.segment = segment
        self.file = file
        self.detail = message


@dataclass(frozen=True, slots=True)
class ControlPoints:
    """A path file's content: cubic Bézier segments of 4 control points (x, y) [m] each,
    finite floats, and whether the last segment closes onto the first."""

    segments: tuple[Segment, ...]
    closed: bool

    @classmethod
    def of(cls, path: Any) -> ControlPoints:
        """The control points of anything with ``segments`` (n, 4, 2) and ``closed``
        (a :class:`controller.path.BezierPath`), e.g. to write it to a file."""
        return parse_path({"closed": bool(path.closed), "segments": path.segments.tolist()})

    def to_dict(self) -> dict[str, Any]:
        """``{"closed": bool, "segments": [[[x, y] * 4] * n]}``, the file schema."""
        return {"closed": self.closed, "segments": [[list(p) for p in s] for s in self.segments]}

    def to_json(self, **extra: Any) -> str:
        """The file schema as JSON, one segment per line; ``extra`` adds e.g. a name."""
        head = "".join(f"  {json.dumps(k)}: {json.dumps(v)},\n" for k, v in extra.items())
        segs = ",\n".join(f"    {json.dumps(seg)}" for seg in self.to_dict()["segments"])
        closed = "true" if self.closed else "false"
        return f'{{\n{head}  "closed": {closed},\n  "segments": [\n{segs}\n  ]\n}}\n'

    def to_toml(self) -> str:
        lines = [f"closed = {'true' if self.closed else 'false'}", "segments = ["]
        for seg in self.segments:
            lines.append(f"  [{', '.join(f'[{x!r}, {y!r}]' for x, y in seg)}],")
        lines.append("]")
        return "\n".join(lines) + "\n"


def _point(pt: Any, what: str, segment: int) -> Point:
    if isinstance(pt, str | bytes) or not isinstance(pt, Sequence) or len(pt) != 2:
        raise PathError(f"{what} must be [x, y], got {_short(pt)}", segment)
    out = []
    for v in pt:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise PathError(f"{what} has a non-number {_short(v)}", segment)
        try:
            f = float(v)
        except OverflowError:
            raise PathError(f"{what} has a number too large: {_short(v)}", segment) from None
        if not math.isfinite(f):
            raise PathError(f"{what} is non-finite: {_short(pt)}", segment)
        out.append(f)
    return (out[0], out[1])


def _segments(segments: Any) -> tuple[Segment, ...]:
    if isinstance(segments, str | bytes) or not isinstance(segments, Sequence):
        raise PathError(f"'segments' must be a list of 4 control points, got {_short(segments)}")
    if not segments:
        raise PathError("a path needs at least one segment")
    out = []
    for i, seg in enumerate(segments):
        if isinstance(seg, str | bytes) or not isinstance(seg, Sequence) or len(seg) != 4:
            raise PathError("needs exactly 4 control points [[x, y], ...]", i)
        p0, p1, p2, p3 = (_point(pt, f"control point {k}", i) for k, pt in enumerate(seg))
        out.append((p0, p1, p2, p3))
    return tuple(out)


def _chain(points: Any, closed: bool) -> tuple[Segment, ...]:
    """Chained points: 3n + 1 (open) or 3n (closed, the last segment ends at points[0])."""
    if isinstance(points, str | bytes) or not isinstance(points, Sequence):
        raise PathError(f"'points' must be a list of [x, y], got {_short(points)}")
    pts = [_point(pt, f"point {j}", max(j - 1, 0) // 3) for j, pt in enumerate(points)]
    m = len(pts)
    if closed:
        if m < 3 or m % 3:
            raise PathError(f"a closed chain needs 3n points (n >= 1), got {m}")
        pts.append(pts[0])
    elif m < 4 or (m - 1) % 3:
        raise PathError(f"an open chain needs 3n + 1 points (n >= 1), got {m}")
    return tuple(
        (pts[3 * i], pts[3 * i + 1], pts[3 * i + 2], pts[3 * i + 3]) for i in range(len(pts) // 3)
    )


def parse_path(data: Any) -> ControlPoints:
    """The control points of a parsed path file (see the module docstring)."""
    if not isinstance(data, dict):
        raise PathError(f"a path file must hold a table/object, got {type(data).__name__}")
    unknown = set(data) - _KEYS
    if unknown:
        raise PathError(f"unknown keys {sorted(unknown)} (expected closed, segments|points)")
    if "closed" not in data:
        raise PathError("missing key 'closed' (true or false)")
    closed = data["closed"]
    if not isinstance(closed, bool):
        raise PathError(f"'closed' must be true or false, got {_short(closed)}")
    if ("segments" in data) == ("points" in data):
        raise PathError("give exactly one of 'segments' and 'points'")
    if "segments" in data:
        return ControlPoints(_segments(data["segments"]), closed)
    return ControlPoints(_chain(data["points"], closed), closed)


def read_path(file: str | PathLike[str]) -> ControlPoints:
    """Read and check a path file (``.json`` or ``.toml``); every error names the file."""
    p = Path(file)
    suffix = p.suffix.lower()
    if suffix not in (".json", ".toml"):
        raise PathError(f"unknown path file type {p.suffix!r} (use .json or .toml)", file=p)
    kind = suffix[1:].upper()
    try:
        text = p.read_text(encoding="utf-8")
        data = json.loads(text) if suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PathError(f"malformed {kind}: {exc}", file=p) from None
    except RecursionError:
        raise PathError(f"malformed {kind}: nested too deeply", file=p) from None
    try:
        return parse_path(data)
    except PathError as exc:
        raise PathError(exc.detail, exc.segment, file=p) from None
    except RecursionError:
        raise PathError("nested too deeply to be a path", file=p) from None


def load_path(file: str | PathLike[str], **kwargs: Any) -> BezierPath:
    """The robot side's path from a file: :func:`read_path`, then
    :class:`controller.path.BezierPath` (``kwargs`` go to it); its geometry errors are
    re-raised as :class:`PathError` naming the file and the segment."""
    # Imported here, not at the top: the plant reads path files through this module and
    # never imports the controller (the dependency direction of DESIGN.md).
    from controller.path import BezierPath, PathGeometryError

    points = read_path(file)
    try:
        return BezierPath(points.segments, points.closed, **kwargs)
    except PathGeometryError as exc:
        raise PathError(exc.detail, exc.segment, file=Path(file)) from None
    except (ArithmeticError, ValueError, TypeError) as exc:
        # anything the checks let through must still name the file
        raise PathError(f"cannot be used as a path: {exc}", file=Path(file)) from None
