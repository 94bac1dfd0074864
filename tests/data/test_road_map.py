"""Tests of the host-side map model: JSON round trip, chunking, scene cut, lights."""

import numpy as np
import pytest

from avplan_jax.data import map_chunks
from avplan_jax.data import road_map as rm
from avplan_jax.data import structs


def _straight_lane(lane_id, y0, length=100.0, lights=()):
  xs = np.array([0.0, length])
  return rm.Lane(
      id=lane_id,
      left=np.stack([xs, [y0 + 1.5] * 2], -1),
      right=np.stack([xs, [y0 - 1.5] * 2], -1),
      light_ids=lights,
  )


def _map():
  return rm.RoadMap(
      lanes=[
          _straight_lane("a", 0.0, lights=("L1",)),
          _straight_lane("b", 500.0),
      ],
      crosswalks=[
          rm.Crosswalk("c", np.array([[50, -5], [54, -5], [54, 5], [50, 5.0]]))
      ],
      lights=[rm.TrafficLight("L1", {"f_red": "red", "f_green": "green"})],
  )


def test_json_round_trip(tmp_path):
  path = str(tmp_path / rm.ROAD_MAP_FILE)
  rm.save_road_map(_map(), path)
  back = rm.load_road_map(path)
  assert [l.id for l in back.lanes] == ["a", "b"]
  np.testing.assert_array_equal(back.lanes[0].left, _map().lanes[0].left)
  assert back.lights[0].face_colours == {"f_red": "red", "f_green": "green"}


def test_bad_json_names_file_and_element(tmp_path):
  path = tmp_path / "m.json"
  path.write_text(
      '{"lanes": [{"id": "x", "left": [[0, 0]], "right": [[0,0],[1,1]],'
      '"successors": [], "left_neighbour": null, "right_neighbour": null,'
      '"light_ids": []}], "crosswalks": [], "lights": []}'
  )
  with pytest.raises(ValueError, match=r"m.json: lane x left"):
    rm.load_road_map(str(path))


def test_chunks_cover_lane_with_shared_ends():
  chunks = map_chunks.chunk_lanes(_map(), points=6, spacing_m=2.0)
  lane_a = chunks.lane_index == 0
  # 100 m at 2 m spacing: 51 points -> 10 chunks of 6 points sharing ends.
  assert lane_a.sum() == 10
  left = chunks.left[lane_a]
  np.testing.assert_allclose(left[0, 0], [0, 1.5])
  np.testing.assert_allclose(left[-1, -1], [100, 1.5])
  np.testing.assert_allclose(left[1:, 0], left[:-1, -1])


def test_scene_map_keeps_nearest_in_scene_frame():
  road = _map()
  chunks = map_chunks.chunk_lanes(road, points=6)
  path = np.stack([np.linspace(10, 40, 30), np.zeros(30)], -1)
  origin = np.array([10.0, 0.0])
  polylines, lights, dropped = map_chunks.scene_map(
      road,
      chunks,
      path,
      origin,
      max_lanes=4,
      max_crosswalks=2,
      crosswalk_points=8,
  )
  assert polylines.lane_valid.all(axis=1).sum() == 4
  assert dropped["lanes_dropped"] == 10 - 4  # lane b is 500 m away: never near
  assert all(l == ("L1",) for l in lights)
  assert (
      polylines.crosswalk_valid[0, :4].all()
      and not polylines.crosswalk_valid[1].any()
  )
  np.testing.assert_allclose(polylines.crosswalk[0, 0], [40, -5])


def test_lane_states_most_restrictive_and_unknown():
  states = rm.lane_states(
      _map(),
      [("L1",), ()],
      [{"f_green"}, {"f_red", "f_green"}, set(), {"other"}],
  )
  S = structs.LaneLightState
  np.testing.assert_array_equal(
      states[:, 0], [S.GREEN, S.RED, S.UNKNOWN, S.UNKNOWN]
  )
  np.testing.assert_array_equal(states[:, 1], [S.NO_LIGHT] * 4)


def test_scene_map_of_empty_map_keeps_padded_shape():
  chunks = map_chunks.chunk_lanes(rm.empty_road_map(), points=7)
  polylines, lights, _ = map_chunks.scene_map(
      rm.empty_road_map(),
      chunks,
      np.zeros((10, 2)),
      np.zeros(2),
      max_lanes=3,
      max_crosswalks=2,
      crosswalk_points=4,
  )
  assert (
      polylines.lane_left.shape == (3, 7, 2) and not polylines.lane_valid.any()
  )
  assert lights == [()] * 3
