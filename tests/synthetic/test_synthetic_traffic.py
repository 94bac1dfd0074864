"""Exact checks of the traffic model's lookups: vehicles ahead on a lane, and the
random draws of vehicle slots made once per batch."""

import types

import numpy as np

from avplan_jax.synthetic.traffic import arrivals
from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.traffic import leaders
from avplan_jax.synthetic.traffic import vehicles

_NUM_LANES = 4


def _vehicles():
  """Two scenes: lane 1 of scene 0 holds three vehicles (rows 1, 0, 2 in order
  along it), lane 2 one; lane 1 of scene 1 two at the very same spot."""
  scene = np.array([0, 0, 0, 0, 1, 1])
  lane = np.array([1, 1, 1, 2, 1, 1], np.int32)
  s = np.array([5.0, 2.0, 9.0, 3.0, 4.0, 4.0])
  route = np.stack([lane, lane, lane, lane], -1)
  return types.SimpleNamespace(scene=scene, route=route, s=s)


def test_next_on_own_lane_exact():
  veh = _vehicles()
  positions = leaders.LanePositions(veh, _NUM_LANES)
  # Row 1 (s=2) is followed by row 0 (s=5), row 0 by row 2 (s=9); the two
  # vehicles at one spot have nobody strictly ahead.
  expected = [2, 0, -1, -1, -1, -1]
  np.testing.assert_array_equal(positions.next_on_own_lane(), expected)
  np.testing.assert_array_equal(
      positions.first_after(veh.scene, veh.route[:, 0], veh.s), expected
  )


def test_first_on_lane_exact():
  veh = _vehicles()
  positions = leaders.LanePositions(veh, _NUM_LANES)
  scene = np.array([0, 0, 0, 1, 1, 1])
  lane = np.array([1, 2, 3, 1, -1, 0])
  # The rearmost vehicle of each lane (the first row of equals); none on lane
  # 3, on a missing lane (-1) or on lane 0.
  expected = [1, 3, -1, 4, -1, -1]
  np.testing.assert_array_equal(positions.first_on_lane(scene, lane), expected)
  np.testing.assert_array_equal(
      positions.first_after(scene, lane, -1.0), expected
  )
  # Sorting only the vehicles on the lanes asked about: the same.
  np.testing.assert_array_equal(
      arrivals.first_on_lanes(veh, _NUM_LANES, scene[:4], lane[:4]),
      expected[:4],
  )
  np.testing.assert_array_equal(
      arrivals.first_on_lanes(veh, _NUM_LANES, np.array([1]), np.array([3])),
      [-1],
  )
  # Any leading shape, as first_after.
  np.testing.assert_array_equal(
      positions.first_on_lane(scene.reshape(2, 3), lane.reshape(2, 3)),
      np.reshape(expected, (2, 3)),
  )


def _context(scene_key, num_slots):
  """The parts of a `TrafficContext` that the random draws use, on a network of
  one lane whose successors 10, 11, 12 are picked with cumulative weights
  0.2, 0.7, 1.0."""
  network = types.SimpleNamespace(
      successors=np.array([[10, 11, 12]]),
      successor_cum_weight=np.array([[0.2, 0.7, 1.0]]),
  )
  return types.SimpleNamespace(
      network=network,
      scene_key=scene_key,
      draws=vehicles.slot_draws(scene_key, num_slots),
  )


def test_slot_draws_are_the_counter_random_values():
  keys = np.array([123, -7], np.int64)
  draws = vehicles.slot_draws(keys, 5)
  assert draws.params.shape == (2, 5, 10) and draws.lateral.shape == (2, 5)
  for s, key in enumerate(keys):
    for slot in (0, 4):
      np.testing.assert_array_equal(
          draws.params[s, slot],
          counter_random.uniform(
              key, slot, vehicles.STREAM_PARAMS, np.arange(10)
          ),
      )
      assert draws.lateral[s, slot] == counter_random.normal(key, slot, 13)
      assert draws.kind[s, slot] == counter_random.uniform(
          key, slot, vehicles.STREAM_PARAMS, 99
      )


def test_route_choices_inside_and_beyond_the_table():
  # Keys whose picks cover the three successors, and whose choice past the
  # table picks another successor than the table's last column would.
  keys = np.array([51, 61], np.int64)
  context = _context(keys, 3)
  # Planned choices (-1), tabled ones and one past the table (hashed).
  choices = np.array([-1, 0, 5, vehicles.TABLED_CHOICES + 3])
  scene = np.array([0, 1, 1, 0])
  slot = np.array([2, 0, 1, 2])
  u = counter_random.uniform(keys[scene], slot, choices, vehicles.STREAM_CHOICE)
  expected = np.array([10, 11, 12])[
      np.minimum((u[:, None] >= np.array([0.2, 0.7, 1.0])).sum(axis=1), 2)
  ]
  got = arrivals.choose_successors(
      context, scene, slot, np.zeros(4, int), choices
  )
  np.testing.assert_array_equal(expected, [11, 10, 10, 12])
  np.testing.assert_array_equal(got, expected)
