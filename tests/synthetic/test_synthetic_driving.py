"""How the synthetic city is driven: signal timing along main roads, scene clocks
consistent with a drive in progress, the expert's road preference, and the
manoeuvres counted as expert events."""

import types

import numpy as np
import pytest

from avplan_jax.synthetic.city import city_builder
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.simulation import expert
from avplan_jax.synthetic.simulation import population
from avplan_jax.synthetic.traffic import signals
from avplan_jax.synthetic.simulation import simulator


@pytest.fixture(scope="module")
def world():
  return simulator.World.build(
      city_builder.generate_city_map(11, cm.MapParams(columns=6, rows=6))
  )


def test_green_window_is_when_the_light_shows_green(world):
  city = world.city
  for light in range(len(city.light_junction)):
    start, green, cycle = signals.green_window(city, light)
    assert 0.0 <= start < cycle and 10.0 < green < cycle
    inside = start + 3 * cycle + np.linspace(0.01, green - 0.01, 15)
    outside = (
        start + 3 * cycle + green + np.linspace(0.01, cycle - green - 0.01, 15)
    )
    colours = signals.light_colours(city, np.concatenate([inside, outside]))
    assert (colours[:15, light] == cm.GREEN).all()
    assert (colours[15:, light] != cm.GREEN).all()


def test_main_roads_get_the_longer_green():
  city = city_builder.generate_city_map(3)
  checked = 0
  for junction in np.flatnonzero(city.junction_signalised):
    lights = np.flatnonzero(city.light_junction == junction)
    lanes = np.zeros(2)  # most incoming lanes of an approach, per axis
    for light in lights:
      axis = city.light_axis[light]
      lanes[axis] = max(lanes[axis], (city.lane_light == light).sum())
    share = (
        city.junction_plan[junction, :2]
        / city.junction_plan[junction, :2].sum()
    )
    if lanes.min() == 1 and lanes.max() >= 2:  # a side street: most to the main
      assert share[lanes.argmax()] >= 0.7
      checked += 1
    elif lanes[0] != lanes[1]:
      assert share[lanes.argmax()] >= 0.55
  assert checked >= 3
  # One cycle for the whole city (so that neighbours can be coordinated).
  plan = city.junction_plan[city.junction_signalised]
  cycle = plan[:, :2].sum(axis=1) + 2.0 * plan[:, 2:].sum(axis=1)
  np.testing.assert_allclose(cycle, cycle[0])


def test_an_ego_starts_as_if_it_came_through_the_green(world):
  network = world.network
  checked = 0
  for index in range(40):
    setup = population.draw_scene(
        world.city, network, world.ped_network, world.starts, 5, index
    )
    lane = setup.ego_route[0]
    preds = [c for c in network.predecessors[lane] if c >= 0]
    lit = [c for c in preds if network.light[network.predecessors[c, 0]] >= 0]
    if len(lit) != len(preds) or not preds:
      continue  # some way in had no light: the clock is free
    passed_on_green = False
    for connector in lit:
      start, green, cycle = signals.green_window(
          world.city, int(network.light[network.predecessors[connector, 0]])
      )
      passed = (
          setup.clock_s
          - (network.length[connector] + setup.ego_s) / setup.ego_v
      )
      passed_on_green |= (passed - start) % cycle < green
    assert passed_on_green, index
    checked += 1
  assert checked >= 10


def test_the_expert_keeps_to_main_roads(world):
  network = world.network
  major = expert.on_major_road(network)
  cum = expert.route_cum_weights(network)
  movement = np.diff(network.successor_cum_weight, axis=1, prepend=0.0)
  forks = np.flatnonzero((network.successors >= 0).sum(axis=1) > 1)
  for lane in forks[:50]:
    succ = network.successors[lane]
    valid = succ >= 0
    weights = movement[lane, valid] * np.where(
        major[succ[valid]], 1.0, expert.MINOR_ROAD_WEIGHT
    )
    np.testing.assert_allclose(
        np.diff(cum[lane, valid], prepend=0.0), weights / weights.sum()
    )
  # Scenes start on main roads more often than not (about half the lanes).
  starts = [
      population.draw_scene(
          world.city, network, world.ped_network, world.starts, 5, index
      ).ego_route[0]
      for index in range(40)
  ]
  assert major[world.starts].mean() < 0.6 < 0.7 < major[starts].mean()


def _manoeuvre_network():
  """Lanes 0, 2, 3, 5, 7 segments (0 ends at a light); connectors 1 (left from
  0, gives way), 4 (right from 3, minor, gives way), 6 (left from 5, major,
  nobody to give way to)."""
  kind = np.array([0, 1, 0, 0, 1, 0, 1, 0])
  movement = np.array([-1, cm.LEFT, -1, -1, cm.RIGHT, -1, cm.LEFT, -1])
  yields_list = np.full((8, 2), -1)
  yields_list[1, 0] = yields_list[4, 0] = 9
  predecessors = np.full((8, 1), -1)
  predecessors[[1, 4, 6], 0] = [0, 3, 5]
  light = np.array([2, -1, -1, -1, -1, -1, -1, -1])
  major = np.array([False, True, False, False, False, False, True, False])
  return types.SimpleNamespace(
      kind=kind,
      movement=movement,
      yields_list=yields_list,
      predecessors=predecessors,
      light=light,
      major=major,
  )


def test_manoeuvres_counted_exactly():
  network = _manoeuvre_network()
  lanes = np.array([0, 0, 1, 1, 2, 3, 4, 4, 5, 6, 6, 7])
  assert expert.manoeuvres(lanes, network) == {
      "left_turn": 2,
      "unprotected_left_turn": 1,
      "right_turn": 1,
      "merge": 1,
  }
  # Starting on a connector is not a manoeuvre begun in the scene.
  assert expert.manoeuvres(np.array([1, 1, 2]), network)["left_turn"] == 0
  events = expert.scene_events(
      np.zeros(12, np.int8), np.full(12, 5.0), np.zeros(12), lanes, network
  )
  assert events["unprotected_left_turn"] == 1 and events["merge"] == 1
