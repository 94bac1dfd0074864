"""What the synthetic AV sensor reports: occlusion, range fade-out and tracking.

Scenes are hand-made ground-truth logs: one ego and a few objects placed on a
generated city (its buildings) or in the open outside it.
"""

import types

import numpy as np
import pytest

from avplan_jax.synthetic.traffic import agent_types
from avplan_jax.synthetic.city import city_builder
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.perception import occlusion
from avplan_jax.synthetic.perception import perception
from avplan_jax.synthetic.simulation import simulator

CAR = (4.5, 1.8, 1.5)
VAN = (5.5, 2.1, 2.4)
BUS = (12.0, 2.5, 3.2)
CHILD = (0.4, 0.4, 1.0)
OPEN_FIELD = types.SimpleNamespace(building_corners=np.zeros((0, 4, 2)))


@pytest.fixture(scope="module")
def city():
  return city_builder.generate_city_map(3, cm.MapParams(columns=4, rows=4))


def _log(ego_xy, objects, num_frames, num_lights=0):
  """A one-scene `SimLog`: a static ego at ego_xy (2,) facing +x and objects.

  objects: list of (kind, extent (3,), xy (F, 2) or (2,), yaw, velocity (2,),
  present (F,) bool or None for always).
  """
  num_objects = len(objects)
  xy = np.zeros((1, num_frames, num_objects, 2))
  yaw = np.zeros((1, num_frames, num_objects), np.float32)
  velocity = np.zeros((1, num_frames, num_objects, 2), np.float32)
  present = np.ones((1, num_frames, num_objects), bool)
  kind = np.zeros((1, num_objects), np.int8)
  extent = np.zeros((1, num_objects, 3), np.float32)
  for o, (k, size, where, heading, speed, seen) in enumerate(objects):
    xy[0, :, o] = where
    yaw[0, :, o] = heading
    velocity[0, :, o] = speed
    if seen is not None:
      present[0, :, o] = seen
    kind[0, o], extent[0, o] = k, size
  frames = lambda *shape, dtype=np.float64: np.zeros(
      (1, num_frames) + shape, dtype
  )
  return simulator.SimLog(
      ego_xy=np.broadcast_to(
          np.asarray(ego_xy, float), (1, num_frames, 2)
      ).copy(),
      ego_yaw=frames(),
      ego_speed=frames(),
      ego_accel=frames(),
      ego_reason=frames(dtype=np.int8),
      ego_lane=frames(dtype=np.int32),
      object_xy=xy,
      object_yaw=yaw,
      object_velocity=velocity,
      object_present=present,
      object_kind=kind,
      object_extent=extent,
      object_key=np.arange(1, num_objects + 1, dtype=np.int64)[None],
      light_colour=frames(num_lights, dtype=np.int8),
  )


def _detected(world, log):
  """(F, O) detections of a one-scene log."""
  detected, _ = perception.detect(world, log, np.array([77], np.int64))
  return detected[:, 0]


def _visible(world, ego_xy, objects):
  """(O,) visible fraction of objects (kind, extent, xy, yaw) from ego_xy."""
  ego_xy = np.asarray(ego_xy, float)
  offset = np.array([o[2] for o in objects]) - ego_xy
  sil = occlusion.silhouettes(
      np.zeros(len(objects), np.int64),
      offset,
      np.array([o[3] for o in objects]),
      np.array([o[1] for o in objects]),
  )
  walls = occlusion.building_depth(
      ego_xy[None], world.building_corners, perception.RANGE_M
  )
  kinds = np.array([o[0] for o in objects])
  return occlusion.visible_fraction(
      sil, walls, np.isin(kinds, perception.OCCLUDER_KINDS)
  )


def _street_beside(building, wall, distance):
  """A point `distance` out from the middle of a wall (k -> k + 1) and the
  wall's direction."""
  start, end = building[wall], building[(wall + 1) % 4]
  along = (end - start) / np.linalg.norm(end - start)
  outward = np.array([along[1], -along[0]])  # right of a counter-clockwise wall
  return 0.5 * (start + end) + outward * distance, along


def test_buildings_leave_lanes_and_sidewalks_free(city):
  corners = city.building_corners
  assert corners.shape == (9, 4, 2)
  edges = np.roll(corners, -1, axis=1) - corners
  turn = (
      edges[..., 0] * np.roll(edges, -1, axis=1)[..., 1]
      - edges[..., 1] * np.roll(edges, -1, axis=1)[..., 0]
  )
  assert (turn > 0).all()  # convex, counter-clockwise
  points = np.concatenate(
      [np.concatenate([lane.left, lane.right]) for lane in city.road_map.lanes]
      + [city.ped_edge_points.reshape(-1, 2)]
  )
  rel = points[:, None, None] - corners[None]
  inside = (
      (edges[None, ..., 0] * rel[..., 1] - edges[None, ..., 1] * rel[..., 0])
      > 0
  ).all(-1)
  assert not inside.any()


def test_an_object_behind_a_block_is_not_reported_one_in_the_open_is(city):
  building = city.building_corners[4]  # the middle block
  ego, along = _street_beside(building, 0, 8.0)
  behind, _ = _street_beside(building, 2, 6.0)  # the street beyond the block
  assert np.linalg.norm(behind - ego) < 0.9 * perception.RANGE_M
  in_open = ego + 30.0 * along
  objects = [
      (agent_types.CAR, CAR, behind, 0.0),
      (agent_types.CAR, CAR, in_open, 0.0),
  ]
  np.testing.assert_array_equal(_visible(city, ego, objects), [0.0, 1.0])
  log = _log(ego, [o + ((0.0, 0.0), None) for o in objects], num_frames=30)
  detected = _detected(city, log)
  assert not detected[:, 0].any()
  assert detected[:, 1].all()


def test_a_block_corner_hides_part_of_an_object(city):
  building = city.building_corners[4]
  corner = building[1]  # where wall 0 ends and wall 1 starts
  _, along = _street_beside(building, 0, 0.0)
  _, side = _street_beside(building, 1, 0.0)
  outward = np.array([along[1], -along[0]])
  ego = corner - 20.0 * along + 8.0 * outward  # in the street before the corner
  # A bus parked along the crossing street just beyond the corner, its rear
  # level with wall 0: its rear shows past the corner, its front is behind
  # the block.
  bus_xy = corner + 8.0 * along + 6.0 * side
  yaw = np.arctan2(side[1], side[0])
  fraction = _visible(city, ego, [(agent_types.BUS, BUS, bus_xy, yaw)])[0]
  assert 0.0 < fraction < 1.0


def test_taller_vehicles_hide_what_is_behind_them():
  ego = np.zeros(2)
  cases = {  # occluder ahead at 15 m, target behind it at 30 m (or 8.5 m)
      "car behind a bus": (
          (agent_types.BUS, BUS),
          (agent_types.CAR, CAR),
          30.0,
      ),
      "bus behind a car": (
          (agent_types.CAR, CAR),
          (agent_types.BUS, BUS),
          30.0,
      ),
      "car behind a car": (
          (agent_types.CAR, CAR),
          (agent_types.CAR, CAR),
          30.0,
      ),
      "car behind a van": (
          (agent_types.VAN, VAN),
          (agent_types.CAR, CAR),
          30.0,
      ),
  }
  seen = {}
  for name, ((front_kind, front), (back_kind, back), distance) in cases.items():
    objects = [
        (front_kind, front, np.array([15.0, 0.0]), 0.0),
        (back_kind, back, np.array([distance, 0.0]), 0.0),
    ]
    seen[name] = _visible(OPEN_FIELD, ego, objects)
  assert seen["car behind a bus"].tolist() == [1.0, 0.0]
  assert seen["car behind a van"].tolist() == [1.0, 0.0]
  assert seen["bus behind a car"].tolist() == [1.0, 1.0]  # seen over the car
  assert seen["car behind a car"].tolist() == [1.0, 1.0]
  # A child just behind a car is hidden; one further back is seen over it.
  near_child = [
      (agent_types.CAR, CAR, np.array([6.0, 0.0]), 0.0),
      (agent_types.PEDESTRIAN, CHILD, np.array([9.0, 0.0]), 0.0),
      (agent_types.PEDESTRIAN, CHILD, np.array([40.0, 0.0]), 0.0),
  ]
  assert _visible(OPEN_FIELD, ego, near_child).tolist() == [1.0, 0.0, 1.0]


def test_detection_fades_out_towards_the_range_limit():
  kind = np.full(7, agent_types.CAR)
  half = float(perception.HALF_RANGE_M[agent_types.CAR])
  softness = perception.RANGE_SOFTNESS_M
  distance = np.array(
      [
          10.0,
          half - 4 * softness,
          half - 1.5 * softness,
          half,
          half + 1.5 * softness,
          149.0,
          151.0,
      ]
  )
  chance = perception.detection_chance(distance, kind, np.ones(7))
  # Logistic fall-off: 1 / (1 + e^-4) four softness widths inside the half range.
  assert chance[0] > 0.999 and chance[1] == pytest.approx(1 / (1 + np.exp(-4)))
  assert (np.diff(chance) < 0).all()
  assert chance[3] == pytest.approx(0.5)
  assert chance[-1] == 0.0 and 0.0 < chance[-2] < 0.05
  # Pedestrians fade out sooner; partly hidden objects are missed more often.
  ped = perception.detection_chance(60.0, agent_types.PEDESTRIAN, 1.0)
  assert ped < perception.detection_chance(60.0, agent_types.CAR, 1.0)
  assert perception.detection_chance(
      30.0, agent_types.CAR, 0.4
  ) == pytest.approx(
      perception.detection_chance(30.0, agent_types.CAR, 1.0)
      * (1.0 - perception.PARTIAL_MISS * 0.6)
  )
  # The draws follow the chance: a car at the half range is seen half the time.
  log = _log(
      np.zeros(2),
      [(agent_types.CAR, CAR, (half, 0.0), 0.0, (0.0, 0.0), None)],
      num_frames=1000,
  )
  assert 0.45 < _detected(OPEN_FIELD, log)[:, 0].mean() < 0.55


def test_tracks_coast_briefly_and_stop():
  detected = np.zeros((30, 1), bool)
  detected[:10] = detected[13:20] = True  # lost for 3 frames, then for 10
  reported, source = perception.track(detected, np.ones_like(detected))
  expected = np.ones(30, bool)
  expected[20 + perception.COAST_FRAMES :] = False
  np.testing.assert_array_equal(reported[:, 0], expected)
  np.testing.assert_array_equal(source[10:13, 0], 9)
  np.testing.assert_array_equal(source[20:25, 0], 19)
  # Out of range: no coasting.
  in_range = np.ones_like(detected)
  in_range[21] = False
  assert not perception.track(detected, in_range)[0][21, 0]


def test_a_hidden_track_coasts_and_comes_back_under_a_new_id(city):
  # Out in the open beyond the city: a car 40 m ahead drives away from the
  # ego at 1 m/s and stops at frame 15; a van appears between them for 3
  # frames, and from frame 15 for 15.
  ego = city.junction_position.min(axis=0) - 1000.0
  frames = np.arange(40)
  moving = frames < 15
  car_xy = ego + np.stack(
      [40.0 + 0.1 * np.minimum(frames, 14), np.zeros(40)], -1
  )
  car_velocity = np.stack([moving * 1.0, np.zeros(40)], -1)
  van_present = ((frames >= 5) & (frames < 8)) | (
      (frames >= 15) & (frames < 30)
  )
  log = _log(
      ego,
      [
          (agent_types.CAR, CAR, car_xy, 0.0, car_velocity, None),
          (
              agent_types.VAN,
              VAN,
              ego + (20.0, 0.0),
              np.pi / 2,
              (0.0, 0.0),
              van_present,
          ),
      ],
      num_frames=40,
      num_lights=len(city.light_faces),
  )
  detected = _detected(city, log)[:, 0]
  np.testing.assert_array_equal(detected, ~van_present)

  def car_rows(churn):
    records = perception.perceive(
        city, log, [0], np.array([77]), seed=0, churn=churn
    )
    counts = np.diff(records.frames["agent_index_interval"], axis=1)[:, 0]
    frame_of_row = np.repeat(frames, counts)
    car = records.agents["extent"][:, 0] < 5.0  # the van is longer
    return frame_of_row[car], records.agents[car]

  coasted = np.arange(15, 15 + perception.COAST_FRAMES)
  expected = np.concatenate([np.arange(15), coasted, np.arange(30, 40)])
  # Lost past its coasting, the car comes back under a new id, as every track
  # of the real L5 scene does; without churn (the first edition) it keeps it.
  gaps_only = perception.IdChurn(median_frames=0.0)
  car_frames, car = car_rows(gaps_only)
  car_ids = car["track_id"]
  np.testing.assert_array_equal(car_frames, expected)
  np.testing.assert_array_equal(
      car_ids, np.where(car_frames < 30, car_ids[0], car_ids[-1])
  )
  assert car_ids[0] != car_ids[-1]
  car_frames, car = car_rows(perception.NO_CHURN)
  np.testing.assert_array_equal(car_frames, expected)
  assert len(set(car["track_id"].tolist())) == 1
  # While hidden, the car's track moves on at its last velocity (it stopped
  # unseen at frame 15).
  centroid = car["centroid"] - ego
  np.testing.assert_allclose(
      centroid[5:8, 0], 40.0 + 0.1 * frames[5:8], atol=0.12
  )
  np.testing.assert_allclose(
      centroid[15:20, 0], 41.4 + 0.1 * (frames[15:20] - 14), atol=0.12
  )
  np.testing.assert_allclose(centroid[20:, 0], 41.4, atol=0.12)
