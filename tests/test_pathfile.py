"""Tests of diffbot_hw.pathfile: the one reader of path files (robot side and plant).

Round trips go through controller.path's geometry; the hostile cases check that every
error is one line naming the file and, where there is one, the segment.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_path import GOOD, replaced, s_curve

from controller.path import BezierPath, figure_eight
from diffbot_hw.pathfile import ControlPoints, PathError, load_path, parse_path, read_path
from sim.world import load_path_points

CONFIG = Path(__file__).resolve().parents[1] / "config" / "paths"


@pytest.fixture(scope="module")
def eight() -> BezierPath:
    return figure_eight()


# ---------------------------------------------------------------- files
def test_json_round_trip(tmp_path, eight):
    f = tmp_path / "p.json"
    f.write_text(ControlPoints.of(eight).to_json(name="x"))
    back = load_path(f)
    assert back.closed and np.array_equal(back.segments, eight.segments)
    assert back.length == eight.length
    assert back.at(12.3) == eight.at(12.3)


def test_toml_round_trip(tmp_path):
    path = s_curve()
    f = tmp_path / "p.toml"
    f.write_text(ControlPoints.of(path).to_toml())
    back = load_path(f)
    assert not back.closed and np.array_equal(back.segments, path.segments)
    assert back.at(4.4) == path.at(4.4)


def test_chained_points_form(tmp_path):
    pts = [[0, 0], [1, 0], [1, 2], [0, 2], [-1, 2], [-1, 0]]
    closed = parse_path({"closed": True, "points": pts})
    assert len(closed.segments) == 2 and closed.closed
    assert closed.segments[0] == ((0, 0), (1, 0), (1, 2), (0, 2))
    assert closed.segments[-1] == ((0, 2), (-1, 2), (-1, 0), (0, 0))
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"closed": True, "points": pts}))
    assert np.array_equal(load_path(f).segments, np.array(closed.segments))
    opened = parse_path({"closed": False, "points": pts[:4]})
    assert len(opened.segments) == 1 and not opened.closed
    for bad, closed_flag in (
        ([[0, 0], [1, 0], [2, 0]], False),
        ([[0, 0], [1, 0], [2, 0], [3, 0]], True),
    ):
        with pytest.raises(PathError, match="3n"):
            parse_path({"closed": closed_flag, "points": bad})


def test_default_path_files():
    eight = load_path(CONFIG / "figure_eight.json")
    ref = figure_eight()
    assert eight.closed
    np.testing.assert_allclose(eight.segments, ref.segments, atol=1e-12)
    lane = load_path(CONFIG / "example_open.toml")
    assert not lane.closed and lane.n_segments == 3
    end = lane.at(lane.length)
    assert (end.x, end.y) == (8.0, 1.0)


@pytest.mark.parametrize(
    ("name", "text", "words"),
    [
        ("p.yaml", "closed: true", "unknown path file type"),
        ("p.json", '{"closed": true, "segments": [', "malformed JSON"),
        ("p.toml", "closed = true\nsegments = [[[0, 0]", "malformed TOML"),
        ("p.json", "[1, 2]", "table/object"),
        ("p.json", '{"segments": []}', "missing key 'closed'"),
        ("p.json", '{"closed": 1, "segments": []}', "true or false"),
        ("p.json", '{"closed": false}', "exactly one"),
        ("p.json", '{"closed": false, "segment": []}', "unknown keys"),
        ("p.json", '{"closed": false, "segments": []}', "at least one"),
        ("p.json", '{"closed": false, "points": [[0, 0], [1, 0]]}', "3n"),
        ("p.toml", "closed = false\npoints = [[0, 0], [1, 0], [2, 0], [3]]", "point 3"),
        (
            "p.json",
            '{"closed": false, "segments": [[[0,0],[1,0],[2,0],[3,0]], [[3,1],[4,1],[5,1],[6,1]]]}',
            "segment 1",
        ),
    ],
)
def test_bad_files(tmp_path, name, text, words):
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(PathError, match=words) as err:
        load_path(f)
    assert str(f) in str(err.value)


def test_bad_file_error_keeps_segment(tmp_path):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"closed": False, "segments": replaced(2, [[6, 1], [7, 1], [8, 1]])}))
    with pytest.raises(PathError) as err:
        load_path(f)
    assert err.value.segment == 2


# ---------------------------------------------------------------- hostile files
@pytest.mark.parametrize(
    ("text", "words", "segment"),
    [
        ('{"closed": true, "segments": ' + "[" * 100_000 + "]" * 100_000 + "}",
         "nested too deeply", None),
        ('{"closed": false, "segments": [[[0,0],[1,0],[2,0],' + "[" * 5000 + "]" * 5000
         + "]]}", "nested too deeply", None),
        ('{"closed": false, "segments": [[[0,0],[1,0],[2,0],[' + "[" * 50 + "]" * 50
         + ', 0]]]}', "control point 3 has a non-number", 0),
        ('{"closed": false, "segments": [[[0,0],[1,0],[2,0],[3,0]], '
         '[[3,0],[1e308,0],[5,0],[6,0]]]}', "beyond", 1),
        ('{"closed": false, "segments": [[[0,0],[1,0],[2,0],[1e999,0]]]}', "non-finite", 0),
        ('{"closed": false, "segments": [[[0,0],[1,0],[2,0],[' + "9" * 400 + ',0]]]}',
         "too large", 0),
        ('{"closed": false, "points": [' + "[" * 50 + "]" * 50 + "]}", "point 0", 0),
    ],
)  # fmt: skip
def test_hostile_files_give_one_line_naming_file_and_segment(tmp_path, text, words, segment):
    f = tmp_path / "evil.json"
    f.write_text(text)
    with pytest.raises(PathError, match=words) as err:
        load_path(f)
    msg = str(err.value)
    assert msg.startswith(f"{f}: ") and "\n" not in msg and len(msg) < 400, msg
    assert err.value.segment == segment and err.value.file == f
    if segment is not None:
        assert msg.count("segment") == 1, msg
        assert msg.startswith(f"{f}: segment {segment}: "), msg


def test_file_errors_name_the_segment_once(tmp_path):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"closed": False, "segments": replaced(2, [[6, 1], [7, 1], [8, 1]])}))
    with pytest.raises(PathError) as err:
        load_path(f)
    assert str(err.value).startswith(f"{f}: segment 2: ")
    assert str(err.value).count("segment 2") == 1


@pytest.mark.parametrize(
    ("segments", "index", "words"),
    [
        (replaced(2, [[6, 1], [7, 1], [8, 1]]), 2, "4 control points"),
        (replaced(1, [[3, 0], [4, 0, 0], [5, 1], [6, 1]]), 1, "control point 1"),
        (replaced(0, [[0, 0], [1, "a"], [2, 0], [3, 0]]), 0, "non-number"),
        (replaced(0, [[0, 0], [1, True], [2, 0], [3, 0]]), 0, "non-number"),
        (replaced(2, [[6, 1], [7, math.nan], [8, 1], [9, 1]]), 2, "non-finite"),
    ],
)
def test_bad_control_points_name_the_segment(segments, index, words):
    with pytest.raises(PathError, match=words) as err:
        parse_path({"closed": False, "segments": segments})
    assert err.value.segment == index and err.value.file is None
    assert str(err.value).startswith(f"segment {index}: ")


def test_geometry_errors_from_a_file_name_file_and_segment(tmp_path):
    f = tmp_path / "gap.toml"
    bad = replaced(2, [[6, 1.5], [7, 1], [8, 1], [9, 1]])
    f.write_text(ControlPoints(tuple(tuple(map(tuple, s)) for s in bad), False).to_toml())
    assert read_path(f).segments[2][0] == (6.0, 1.5)  # the format is fine ...
    with pytest.raises(PathError, match="gap") as err:  # ... the geometry is not
        load_path(f)
    assert str(err.value).startswith(f"{f}: segment 2: ") and err.value.segment == 2
    good = ControlPoints(tuple(tuple(map(tuple, s)) for s in GOOD), False)
    assert parse_path(json.loads(good.to_json())) == good


def test_the_plant_reads_toml_paths_with_the_same_reader():
    points, closed = load_path_points(CONFIG / "example_open.toml", per_segment=10)
    lane = load_path(CONFIG / "example_open.toml")
    assert not closed and len(points) == 3 * 10 + 1
    assert points[0] == (0.0, 0.0) and points[-1] == (8.0, 1.0)
    for x, y in points[::5]:  # every drawn point lies on the robot's path
        _, dist = lane.nearest(x, y)
        assert dist < 1e-9
    with pytest.raises(PathError, match="unknown keys"):
        load_path_points(CONFIG / ".." / "sim.toml")


def test_the_plant_side_of_the_reader_never_imports_the_controller():
    code = (
        "import sys, sim.world, sim.cli, diffbot_hw.pathfile\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'controller'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
