"""The L5 semantic map reader: the shipped mock, a built map end to end, bad input.

Expected world coordinates come from textbook WGS84 formulas written out here
(not from `geodetic`), and expected field numbers from bytes written by hand.
"""

import json
import re
import struct

import numpy as np
import pytest
import zarr

from avplan_jax.data import l5_semantic_map as sm
from avplan_jax.data import road_map as rm
from avplan_jax.data import structs
from tests import shared_data

if not shared_data.has_l5_sample():  # every test reads its map or meta.json
  pytest.skip(shared_data.ABSENT, allow_module_level=True)

SAMPLE = shared_data.L5_SAMPLE_DIR
MOCK_MAP = SAMPLE / "semantic_map.pb"
META = shared_data.L5_SAMPLE_META
WORLD_TO_ECEF = np.asarray(json.loads(META.read_text())["world_to_ecef"])

# The mock, decoded by hand (tag byte = field << 3 | wire type; sint32 zigzag):
#   12 26            MapFragment.elements (2), 38 bytes
#     12 24          MapElement.element (2): no id (1) at all
#       1a 22        Element.lane (3)
#         1a 0f      Lane.left_boundary (3)
#           0a 03 02 04 06   vertex_deltas_x_cm (1) packed: 1, 2, 3
#           12 03 14 14 14   vertex_deltas_y_cm (2): 10, 10, 10
#           1a 03 00 00 00   vertex_deltas_z_cm (3): 0, 0, 0
#         22 0f      Lane.right_boundary (4): x 1, 2, 3; y 30, 30, 30; z 0, 0, 0
# So one lane, with no id and no geo_frame.
MOCK_LEFT_DELTAS_CM = ([1, 2, 3], [10, 10, 10])
MOCK_RIGHT_DELTAS_CM = ([1, 2, 3], [30, 30, 30])


def _expected_world_xy(lat_deg, lng_deg, alt_m, bearing_deg, local_xyz):
  """Textbook local frame -> ECEF -> world, as road_network.proto describes it."""
  a, f = 6378137.0, 1.0 / 298.257223563
  e2 = f * (2.0 - f)
  lat, lng, bearing = np.radians([lat_deg, lng_deg, bearing_deg])
  n = a / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
  origin = np.array(
      [
          (n + alt_m) * np.cos(lat) * np.cos(lng),
          (n + alt_m) * np.cos(lat) * np.sin(lng),
          (n * (1.0 - e2) + alt_m) * np.sin(lat),
      ]
  )
  up = np.array(
      [np.cos(lat) * np.cos(lng), np.cos(lat) * np.sin(lng), np.sin(lat)]
  )
  east = np.cross([0.0, 0.0, 1.0], up)
  east /= np.linalg.norm(east)
  north = np.cross(up, east)
  x_axis = np.cos(bearing) * east - np.sin(bearing) * north
  y_axis = np.sin(bearing) * east + np.cos(bearing) * north
  local = np.asarray(local_xyz, np.float64)
  ecef = (
      origin
      + local[:, :1] * x_axis
      + local[:, 1:2] * y_axis
      + local[:, 2:] * up
  )
  homogeneous = np.concatenate([ecef, np.ones((len(ecef), 1))], axis=1)
  return np.linalg.solve(WORLD_TO_ECEF, homogeneous.T).T[:, :2]


def _xyz(points_xy):
  points = np.asarray(points_xy, np.float64)
  return np.concatenate([points, np.zeros((len(points), 1))], axis=1)


# -------------------------------------------------------------------- the mock


def test_mock_holds_one_lane_without_id_or_frame():
  fragment = sm.parse_fragment(MOCK_MAP.read_bytes(), str(MOCK_MAP))
  assert len(fragment.elements) == 1
  element = fragment.elements[0]
  assert element.element.WhichOneof("element") == "lane"
  assert element.id.id == b""
  lane = element.element.lane
  assert not lane.HasField("geo_frame")
  for boundary, (x, y) in (
      (lane.left_boundary, MOCK_LEFT_DELTAS_CM),
      (lane.right_boundary, MOCK_RIGHT_DELTAS_CM),
  ):
    assert list(boundary.vertex_deltas_x_cm) == x
    assert list(boundary.vertex_deltas_y_cm) == y
    assert list(boundary.vertex_deltas_z_cm) == [0, 0, 0]


def test_mock_reads_as_empty_map_with_the_lane_counted():
  road_map, stats = sm.read_semantic_map(
      str(MOCK_MAP), str(META), return_stats=True
  )
  assert (
      road_map.lanes == []
      and road_map.crosswalks == []
      and road_map.lights == []
  )
  assert stats.elements == 1
  assert dict(stats.kinds) == {"lane": 1}
  assert dict(stats.problems) == {sm.ELEMENT_WITHOUT_ID: 1}
  assert (
      "element #0 (lane) has no id" in stats.examples[sm.ELEMENT_WITHOUT_ID][0]
  )
  assert stats.kept == {
      "lanes": 0,
      "crosswalks": 0,
      "traffic_lights": 0,
      "face_groups": 0,
  }
  with pytest.raises(
      ValueError, match=r"semantic_map.pb: element #0 \(lane\) has no id"
  ):
    sm.read_semantic_map(str(MOCK_MAP), str(META), strict=True)


def test_mock_lane_with_id_and_frame_added_by_hand():
  """The mock's lane bytes, given an id and a geo frame written byte by byte."""
  lat_e7, lng_e7, alt_cm, bearing = 374_290_000, -1_221_540_000, 1234, 30.0
  origin = (
      b"\x0d"
      + struct.pack("<i", lat_e7)  # GeoLocation.lat_e7 (1) sfixed32
      + b"\x15"
      + struct.pack("<i", lng_e7)  # lng_e7 (2) sfixed32
      + b"\x18"
      + bytes([0xA4, 0x13])
  )  # altitude_cm (3) zigzag 2468
  frame = (
      b"\x0a"
      + bytes([len(origin)])
      + origin
      + b"\x15"
      + struct.pack("<f", bearing)
  )
  mock = MOCK_MAP.read_bytes()
  lane_body = mock[6:]  # after 12 26 / 12 24 / 1a 22: the two boundaries
  lane = b"\x12" + bytes([len(frame)]) + frame + lane_body  # Lane.geo_frame (2)
  element = (
      b"\x0a\x06\x0a\x04mock"  # MapElement.id.id
      + b"\x12"
      + bytes([len(lane) + 2])
      + b"\x1a"
      + bytes([len(lane)])
      + lane
  )
  data = b"\x12" + bytes([len(element)]) + element
  road_map, stats = sm.read_semantic_map_bytes(data, WORLD_TO_ECEF, strict=True)
  assert [l.id for l in road_map.lanes] == ["mock"] and not stats.problems
  # Deltas are cumulative: x 1, 3, 6 cm; y 10, 20, 30 cm (left) / 30, 60, 90 cm.
  left_local = [[0.01, 0.10, 0], [0.03, 0.20, 0], [0.06, 0.30, 0]]
  right_local = [[0.01, 0.30, 0], [0.03, 0.60, 0], [0.06, 0.90, 0]]
  args = (lat_e7 / 1e7, lng_e7 / 1e7, alt_cm / 100.0, bearing)
  np.testing.assert_allclose(
      road_map.lanes[0].left, _expected_world_xy(*args, left_local), atol=1e-6
  )
  np.testing.assert_allclose(
      road_map.lanes[0].right, _expected_world_xy(*args, right_local), atol=1e-6
  )


def test_hand_written_light_and_arrow_face():
  # Light "L" (TrafficControlElement.traffic_light = 29, face_states = 3) and face
  # "f" of kind signal_left_arrow_green_face (31): tags 29 << 3 | 2 = ea 01 and
  # 31 << 3 | 2 = fa 01.
  light = b"\xea\x01\x05\x1a\x03\x0a\x01f"  # TrafficLight{face_states{id: "f"}}
  light_element = (
      b"\x0a\x03\x0a\x01L"
      + b"\x12"
      + bytes([len(light) + 2])
      + b"\x22"
      + bytes([len(light)])
      + light
  )
  face = b"\xfa\x01\x00"
  face_element = b"\x0a\x03\x0a\x01f" + b"\x12\x05\x22\x03" + face
  data = (
      b"\x12"
      + bytes([len(light_element)])
      + light_element
      + b"\x12"
      + bytes([len(face_element)])
      + face_element
  )
  road_map, stats = sm.read_semantic_map_bytes(data, WORLD_TO_ECEF, strict=True)
  assert dict(stats.kinds) == {"traffic_light": 1, "face": 1}
  assert road_map.lights == [rm.TrafficLight("L", {"f": "green"})]


# ------------------------------------------------------- a built map, end to end

FRAME = sm.GeoFrame(
    lat_deg=37.429, lng_deg=-122.154, alt_m=10.0, bearing_deg=0.0
)
FRAME_D = sm.GeoFrame(
    lat_deg=37.4291, lng_deg=-122.1539, alt_m=None, bearing_deg=45.0
)
FRAME_CW = sm.GeoFrame(
    lat_deg=37.429, lng_deg=-122.154, alt_m=10.0, bearing_deg=90.0
)
BALL = {"vuem": "green", "OD0J": "yellow", "9bGo": "red"}
ARROW = {"arrG": "green", "arrR": "red"}


def _lane(lane_id, left, right, **kwargs):
  return rm.Lane(
      lane_id, np.asarray(left, float), np.asarray(right, float), **kwargs
  )


def _intersection_map():
  """Through lane A -> B, left turn A -> C, D beside A; light LhR9 with arrows."""
  lanes = [
      _lane(
          "A",
          [[0, 0], [25, 0], [50, 0]],
          [[0, -3.5], [25, -3.5], [50, -3.5]],
          successors=("B", "C"),
          left_neighbour="D",
          light_ids=("LhR9",),
      ),
      _lane("B", [[50, 0], [100, 0]], [[50, -3.5], [100, -3.5]]),
      _lane(
          "C",
          [[50, 0], [55, 5], [57, 10]],
          [[50, -3.5], [58.5, 3.5], [60.5, 10]],
          light_ids=("LhR9",),
      ),
      _lane(
          "D",
          [[0, 3.5], [50, 3.5]],
          [[0, 0], [50, 0]],
          right_neighbour="A",
          light_ids=("LhR9",),
      ),
  ]
  crosswalks = [
      rm.Crosswalk("cw1", np.array([[60, -5], [64, -5], [64, 5], [60, 5.0]]))
  ]
  lights = [rm.TrafficLight("LhR9", {**BALL, **ARROW})]
  return rm.RoadMap(lanes, crosswalks, lights)


def _write_intersection(path):
  sm.write_semantic_map(
      _intersection_map(),
      str(path),
      FRAME,
      element_frames={"D": FRAME_D, "cw1": FRAME_CW},
      face_kinds={
          "arrG": "signal_left_arrow_green_face",
          "arrR": "signal_left_arrow_red_face",
      },
      # The through lane names the ball faces, the turn lane the arrows, D only
      # the light itself.
      lane_controls={
          "A": ["LhR9", *BALL],
          "C": ["LhR9", *ARROW],
          "D": ["LhR9"],
      },
  )


def _frame_args(frame):
  return (frame.lat_deg, frame.lng_deg, frame.alt_m or 0.0, frame.bearing_deg)


def test_built_map_world_coordinates(tmp_path):
  path = tmp_path / "semantic_map.pb"
  _write_intersection(path)
  road_map, stats = sm.read_semantic_map(
      str(path), str(META), return_stats=True
  )
  assert not stats.problems
  assert dict(stats.kinds) == {
      "lane": 4,
      "pedestrian_crosswalk": 1,
      "traffic_light": 1,
      "face": 5,
  }
  local = {lane.id: lane for lane in _intersection_map().lanes}
  for lane in road_map.lanes:
    frame = FRAME_D if lane.id == "D" else FRAME
    np.testing.assert_allclose(
        lane.left,
        _expected_world_xy(*_frame_args(frame), _xyz(local[lane.id].left)),
        atol=1e-6,
    )
    np.testing.assert_allclose(
        lane.right,
        _expected_world_xy(*_frame_args(frame), _xyz(local[lane.id].right)),
        atol=1e-6,
    )
  (crosswalk,) = road_map.crosswalks
  np.testing.assert_allclose(
      crosswalk.polygon,
      _expected_world_xy(
          *_frame_args(FRAME_CW), _xyz([[60, -5], [64, -5], [64, 5], [60, 5]])
      ),
      atol=1e-6,
  )


def test_built_map_world_frame_is_near_enu(tmp_path):
  # Near the dataset's origin the world frame is close to East-North: lane A's
  # 50 m eastward boundary stays 50 m long and within 1 deg of world +x.
  path = tmp_path / "semantic_map.pb"
  _write_intersection(path)
  lane_a = sm.read_semantic_map(str(path), str(META)).lanes[0]
  step = lane_a.left[-1] - lane_a.left[0]
  np.testing.assert_allclose(np.linalg.norm(step), 50.0, atol=1e-3)
  assert abs(np.degrees(np.arctan2(step[1], step[0]))) < 1.0


def test_built_map_connectivity(tmp_path):
  path = tmp_path / "semantic_map.pb"
  _write_intersection(path)
  lanes = {l.id: l for l in sm.read_semantic_map(str(path), str(META)).lanes}
  assert lanes["A"].successors == ("B", "C")
  assert lanes["A"].left_neighbour == "D" and lanes["A"].right_neighbour is None
  assert lanes["D"].right_neighbour == "A" and lanes["D"].left_neighbour is None
  assert lanes["B"].successors == () and lanes["C"].successors == ()


def test_lanes_are_coloured_by_the_faces_they_name(tmp_path):
  path = tmp_path / "semantic_map.pb"
  _write_intersection(path)
  road_map, stats = sm.read_semantic_map(
      str(path), str(META), return_stats=True
  )
  lanes = {l.id: l for l in road_map.lanes}
  assert lanes["A"].light_ids == ("faces:9bGo,OD0J,vuem",)
  assert lanes["C"].light_ids == ("faces:arrG,arrR",)
  assert lanes["D"].light_ids == ("LhR9",) and lanes["B"].light_ids == ()
  assert stats.kept == {
      "lanes": 4,
      "crosswalks": 1,
      "traffic_lights": 1,
      "face_groups": 2,
  }
  assert road_map.light_by_id()["LhR9"].face_colours == {**BALL, **ARROW}
  order = ["A", "B", "C", "D"]
  states = rm.lane_states(
      road_map,
      [lanes[i].light_ids for i in order],
      [{"vuem", "arrR"}, set(), {"arrG", "9bGo"}],
  )
  s = structs.LaneLightState
  np.testing.assert_array_equal(
      states,
      [
          [s.GREEN, s.NO_LIGHT, s.RED, s.RED],  # green ball, red arrow
          [s.UNKNOWN, s.NO_LIGHT, s.UNKNOWN, s.UNKNOWN],  # nothing lit
          [s.RED, s.NO_LIGHT, s.GREEN, s.RED],  # red ball, green arrow
      ],
  )


def test_writer_default_controls_round_trip(tmp_path):
  # Without lane_controls a lane names its lights and all their faces, which
  # reads back as the same light ids.
  path = tmp_path / "semantic_map.pb"
  sm.write_semantic_map(_intersection_map(), str(path), FRAME)
  road_map = sm.read_semantic_map(str(path), str(META))
  assert [l.light_ids for l in road_map.lanes] == [
      ("LhR9",),
      (),
      ("LhR9",),
      ("LhR9",),
  ]
  assert [l.id for l in road_map.lights] == ["LhR9"]


def test_zarr_face_ids_colour_lanes(tmp_path):
  """The sample zarr's <U16 face and light ids match the map's decoded GlobalIds."""
  root = zarr.open(str(SAMPLE / "single_scene.zarr"), mode="r")
  faces = root["traffic_light_faces"][:]
  intervals = root["frames"]["traffic_light_faces_index_interval"]
  faces_of = {}
  for face_id, light_id in zip(faces["face_id"], faces["traffic_light_id"]):
    faces_of.setdefault(str(light_id), set()).add(str(face_id))
  # Colours are ours (the real ones live in the real map): sorted faces of each
  # light are red, yellow, green.
  lights = [
      rm.TrafficLight(l, dict(zip(sorted(f), ("red", "yellow", "green"))))
      for l, f in sorted(faces_of.items())
  ]
  lanes = [
      _lane(
          f"lane_{l.id}",
          [[0, 0], [10, 0]],
          [[0, -3], [10, -3]],
          light_ids=(l.id,),
      )
      for l in lights
  ]
  path = tmp_path / "semantic_map.pb"
  sm.write_semantic_map(rm.RoadMap(lanes, [], lights), str(path), FRAME)
  road_map = sm.read_semantic_map(str(path), str(META))
  assert {l.id: set(l.face_colours) for l in road_map.lights} == faces_of

  def active(frame):
    start, stop = intervals[frame]
    rows = faces[start:stop]
    return {
        str(f)
        for f in rows["face_id"][rows["traffic_light_face_status"][:, 0] > 0.5]
    }

  states = rm.lane_states(
      road_map, [l.light_ids for l in road_map.lanes], [active(0), active(247)]
  )
  by_light = {lane.light_ids[0]: k for k, lane in enumerate(road_map.lanes)}
  s = structs.LaneLightState
  # Frame 0 lights +Y8k (aLv7: first of +Y8k, MGkm, dtRI -> red) and bjps (3VcD:
  # second of 63+P, bjps, pQRu -> yellow); frame 247 yYqI (Ae1d: third -> green).
  expected_0 = {l: s.UNKNOWN for l in by_light} | {
      "aLv7": s.RED,
      "3VcD": s.YELLOW,
  }
  expected_247 = {l: s.UNKNOWN for l in by_light} | {"Ae1d": s.GREEN}
  assert {l: states[0, k] for l, k in by_light.items()} == expected_0
  assert {l: states[1, k] for l, k in by_light.items()} == expected_247


# ------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "content",
    [
        np.random.default_rng(0).bytes(256),
        b"lanes:\n  - this is a text file, not a map\n",
        b"\x18\x05",  # parses (an unknown field 3), but is no MapFragment
        b"",
    ],
)
def test_not_a_map_names_the_file(tmp_path, content):
  path = tmp_path / "broken.pb"
  path.write_bytes(content)
  with pytest.raises(ValueError, match=r"broken.pb: (not a|the file is empty)"):
    sm.read_semantic_map(str(path), str(META))


def _broken_fragment(only=None):
  """A valid map plus one element or reference of each broken kind (or `only` one)."""
  breaks = lambda problem: only in (None, problem)  # noqa: E731
  good = rm.RoadMap(
      lanes=[
          _lane(
              "A",
              [[0, 0], [50, 0]],
              [[0, -3.5], [50, -3.5]],
              successors=("G", "gone")
              if breaks(sm.LANE_MISSING_SUCCESSOR)
              else ("G",),
              left_neighbour="far"
              if breaks(sm.LANE_MISSING_NEIGHBOUR)
              else None,
              light_ids=("L",),
          ),
          _lane("G", [[50, 0], [90, 0]], [[50, -3.5], [90, -3.5]]),
          _lane("nobound", [[0, 9], [5, 9]], [[0, 6], [5, 6]]),
          _lane("noframe", [[0, 19], [5, 19]], [[0, 16], [5, 16]]),
      ],
      crosswalks=[rm.Crosswalk("thin", np.array([[0, 0], [1, 0], [1, 1.0]]))],
      lights=[rm.TrafficLight("L", {"f": "red"})],
  )
  controls = ["L", "f"] + (
      ["nosuch"] if breaks(sm.LANE_MISSING_CONTROL) else []
  )
  fragment = sm.fragment_from_road_map(
      good, FRAME, lane_controls={"A": controls}
  )
  by_id = {e.id.id.decode(): e for e in fragment.elements}
  if breaks(sm.LANE_BAD_BOUNDARY):
    by_id["nobound"].element.lane.ClearField("right_boundary")
  if breaks(sm.LANE_WITHOUT_GEO_FRAME):
    by_id["noframe"].element.lane.ClearField("geo_frame")
  if breaks(sm.CROSSWALK_BAD_POLYGON):
    del by_id["thin"].element.traffic_control_element.points_x_deltas_cm[-1]
  if breaks(sm.LIGHT_MISSING_FACE):
    light = by_id["L"].element.traffic_control_element.traffic_light
    light.face_states.add(id=b"ghost")
  if breaks(sm.DUPLICATE_ID):
    fragment.elements.add().CopyFrom(by_id["G"])  # element #7, id G again
  if breaks(sm.FACE_WITHOUT_LIGHT):
    lonely = fragment.elements.add()
    lonely.id.id = b"lonely"
    lonely.element.traffic_control_element.signal_green_face.SetInParent()
  return fragment


EXPECTED_PROBLEMS = {
    sm.LANE_BAD_BOUNDARY: "lane 'nobound' (element #2) right_boundary: 0 vertices",
    sm.LANE_WITHOUT_GEO_FRAME: "lane 'noframe' (element #3) has no geo_frame",
    sm.CROSSWALK_BAD_POLYGON: "crosswalk 'thin' (element #4): x/y/z delta lists",
    sm.DUPLICATE_ID: "element #7 (lane) repeats id 'G'",
    sm.LANE_MISSING_SUCCESSOR: "lane 'A' lanes_ahead names 'gone'",
    sm.LANE_MISSING_NEIGHBOUR: "lane 'A' adjacent_lane_change_left names 'far'",
    sm.LANE_MISSING_CONTROL: "lane 'A' traffic_controls names 'nosuch'",
    sm.LIGHT_MISSING_FACE: "traffic light 'L' face_states names 'ghost'",
    sm.FACE_WITHOUT_LIGHT: "face 'lonely' belongs to no traffic light",
}


def test_broken_elements_are_skipped_and_counted():
  data = _broken_fragment().SerializeToString()
  road_map, stats = sm.read_semantic_map_bytes(
      data, WORLD_TO_ECEF, source="m.pb"
  )
  assert dict(stats.problems) == {problem: 1 for problem in EXPECTED_PROBLEMS}
  for problem, message in EXPECTED_PROBLEMS.items():
    assert len(stats.examples[problem]) == 1
    assert stats.examples[problem][0].startswith(f"m.pb: {message}")
  lanes = {l.id: l for l in road_map.lanes}
  assert sorted(lanes) == ["A", "G"]
  assert lanes["A"].successors == ("G",) and lanes["A"].left_neighbour is None
  assert lanes["A"].light_ids == ("L",)  # it names all of L's faces: f
  assert road_map.crosswalks == []
  assert road_map.light_by_id()["L"].face_colours == {"f": "red"}
  assert "problems: crosswalk_bad_polygon 1" in stats.summary()


def test_intact_fragment_has_no_problem():
  data = _broken_fragment(only="none of them").SerializeToString()
  road_map, stats = sm.read_semantic_map_bytes(data, WORLD_TO_ECEF, strict=True)
  assert not stats.problems and len(road_map.lanes) == 4


@pytest.mark.parametrize("problem", sorted(EXPECTED_PROBLEMS))
def test_strict_raises_naming_file_and_element(problem):
  data = _broken_fragment(only=problem).SerializeToString()
  with pytest.raises(
      ValueError,
      match="^"
      + re.escape(f"m.pb: {EXPECTED_PROBLEMS[problem]}")
      + r".*\["
      + problem
      + r"\]$",
  ):
    sm.read_semantic_map_bytes(data, WORLD_TO_ECEF, source="m.pb", strict=True)


def test_writer_rejects_unknown_face_kind(tmp_path):
  with pytest.raises(
      ValueError, match=r"face 'vuem': unknown face kind 'blue'"
  ):
    sm.write_semantic_map(
        _intersection_map(),
        str(tmp_path / "m.pb"),
        FRAME,
        face_kinds={"vuem": "blue"},
    )
