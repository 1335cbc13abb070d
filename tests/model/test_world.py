"""Map files in the protocol's kind,x,y format: round trip and every malformation refused."""

import numpy as np
import pytest

from fastslam_lite.errors import MapFormatError
from fastslam_lite.model.world import World

GOOD = "kind,x,y\nwaypoint,0,0\nwaypoint,20,0\nwaypoint,20,20\nlandmark,10,2\nlandmark,22,10\n"


def write(tmp_path, text, name="map.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_roundtrip_keeps_order_and_values(tmp_path):
    w = World.from_csv(write(tmp_path, GOOD))
    assert w.name == "map"
    np.testing.assert_array_equal(w.waypoints, [[0, 0], [20, 0], [20, 20]])
    np.testing.assert_array_equal(w.landmarks, [[10, 2], [22, 10]])
    out = tmp_path / "out.csv"
    w.to_csv(out)
    w2 = World.from_csv(out)
    np.testing.assert_array_equal(w2.waypoints, w.waypoints)
    np.testing.assert_array_equal(w2.landmarks, w.landmarks)


@pytest.mark.parametrize(
    "text, problem",
    [
        ("", "empty"),
        ("\n\n", "empty"),
        ("type,x,y\nwaypoint,0,0\n", "line 1: header"),
        ("kind,x,y\nwaypoint,0,0\nwaypoint,1,0\n", "at least 3 waypoints"),
        ("kind,x,y\nwaypoint,0,0\nwaypoint,1,zero\nwaypoint,1,1\n", "line 3: x and y must be numbers"),
        ("kind,x,y\nwaypoint,0,0\nwaypoint,1,0\nwaypoint,1,nan\n", "line 4: x and y must be finite"),
        ("kind,x,y\nwaypoint,0,0\nwaypoint,1,0\nwaypoint,1,1\ntree,3,3\n", "line 5: unknown kind 'tree'"),
        ("kind,x,y\nwaypoint,0,0\nwaypoint,1,0\nwaypoint,1,0\nwaypoint,0,1\n", "line 4: waypoint repeats"),
        ("kind,x,y\nwaypoint,0,0\nwaypoint,1,0\nwaypoint,0,1\nwaypoint,0,0\n", "line 2: waypoint repeats"),
        ("kind,x,y\nwaypoint,0,0\nwaypoint,1,0\nwaypoint,1,1\nlandmark,5000,0\n", "line 5: landmark is 4999 m"),
        ("kind,x,y\nwaypoint,0,0,1\n", "line 2: expected 3 cells"),
    ],
)
def test_malformed_maps_are_refused_with_file_line_and_problem(tmp_path, text, problem):
    p = write(tmp_path, text)
    with pytest.raises(MapFormatError) as e:
        World.from_csv(p)
    assert str(p) in str(e.value)
    assert problem in str(e.value)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(MapFormatError, match="cannot read"):
        World.from_csv(tmp_path / "nope.csv")


def test_arrays_are_validated_and_read_only():
    with pytest.raises(ValueError, match="at least 3"):
        World(np.zeros((2, 2)), np.zeros((0, 2)))
    w = World(np.array([[0, 0], [1, 0], [0, 1.0]]), np.array([[2.0, 2.0]]))
    with pytest.raises(ValueError):
        w.waypoints[0, 0] = 5.0


def test_utf8_byte_order_mark_is_accepted(tmp_path):
    """Excel saves 'CSV UTF-8' with a byte-order mark; the map reads as without it."""
    plain = World.from_csv(write(tmp_path, GOOD))
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + GOOD.replace("\n", "\r\n").encode("utf-8"))
    w = World.from_csv(bom)
    np.testing.assert_array_equal(w.waypoints, plain.waypoints)
    np.testing.assert_array_equal(w.landmarks, plain.landmarks)


def test_non_utf8_map_is_refused(tmp_path):
    p = tmp_path / "latin1.csv"
    p.write_bytes(GOOD.replace("waypoint,0,0", "waypoint,0,0\xe9").encode("latin-1"))
    with pytest.raises(MapFormatError, match="not a UTF-8 text file"):
        World.from_csv(p)
