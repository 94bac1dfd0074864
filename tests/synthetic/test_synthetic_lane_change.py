"""The expert's lane changes: they happen, smoothly, and collide with nobody."""

import numpy as np
import pytest

from avplan_jax.synthetic.city import city_builder
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.simulation import expert
from avplan_jax.synthetic.simulation import lane_change
from avplan_jax.synthetic.simulation import population
from avplan_jax.synthetic.simulation import simulator
from tests import log_overlaps

_SCENES = 24
_FRAMES = 200
_EGO_LENGTH, _EGO_WIDTH = 4.87, 1.85  # the ego's box, as in the L5 format


@pytest.fixture(scope="module")
def world():
  return simulator.World.build(
      city_builder.generate_city_map(11, cm.MapParams(columns=6, rows=6))
  )


@pytest.fixture(scope="module")
def log(world):
  setups = [
      population.draw_scene(
          world.city, world.network, world.ped_network, world.starts, 8, i
      )
      for i in range(_SCENES)
  ]
  return simulator.simulate(world, setups, _FRAMES, warmup_frames=20)


def _changes(world, log):
  """(scene, frame) of every lane change: the frame before the ego's lane
  becomes the street lane beside it."""
  network = world.network
  lane = log.ego_lane
  street = network.kind[lane] == cm.SEGMENT
  moved = (lane[:, 1:] != lane[:, :-1]) & street[:, 1:] & street[:, :-1]
  scene, frame = np.nonzero(moved)
  before, after = lane[scene, frame], lane[scene, frame + 1]
  beside = (network.left_neighbour[before] == after) | (
      network.right_neighbour[before] == after
  )
  assert beside.all()  # a change only ever goes to the lane beside
  return scene, frame


def test_lane_changes_happen_and_are_counted(world, log):
  scene, _ = _changes(world, log)
  assert len(scene) >= 3
  counted = sum(
      expert.scene_events(
          log.ego_reason[s],
          log.ego_speed[s],
          log.ego_accel[s],
          log.ego_lane[s],
          world.network,
      )["lane_change"]
      for s in range(_SCENES)
  )
  assert counted == len(scene)


def test_the_ego_moves_across_smoothly(world, log):
  scene, frame = _changes(world, log)
  for s, f in zip(scene, frame):
    window = slice(max(f - 5, 0), min(f + 45, _FRAMES))
    xy, yaw = log.ego_xy[s, window], log.ego_yaw[s, window]
    # Sideways motion relative to the body: no jump at the switch of lanes.
    step = np.diff(xy, axis=0)
    sideways = np.abs(
        -np.sin(yaw[:-1]) * step[:, 0] + np.cos(yaw[:-1]) * step[:, 1]
    )
    assert sideways.max() < 0.2, (s, f, sideways.max())
    assert np.abs(np.diff(np.unwrap(yaw))).max() < 0.05
  # Somewhere the body is seen between the lanes: the change is gradual.
  network = world.network
  s, f = scene[0], frame[0] + 1
  lane = log.ego_lane[s, f]
  start = network.centre[lane, 0]
  direction = network.centre[lane, 1] - start
  direction /= np.linalg.norm(direction)
  off = np.cross(direction, log.ego_xy[s, f] - start)
  assert 1.0 < abs(off) < network.width[lane] + 0.5


def test_no_overlap_with_anyone_during_lane_changes(log):
  checked = 0
  for s in range(_SCENES):
    hits, frame, obj = log_overlaps.ego_overlaps_nearby(
        log, s, np.array([_EGO_LENGTH, _EGO_WIDTH])
    )
    assert not hits.any(), s
    checked += len(frame)
  assert checked > 5_000


def test_the_ego_never_enters_a_junction_on_red(world, log):
  network = world.network
  lane = log.ego_lane
  entered = (lane[:, 1:] != lane[:, :-1]) & (
      network.kind[lane[:, 1:]] == cm.CONNECTOR
  )
  scene, frame = np.nonzero(entered)
  light = network.light[lane[scene, frame]]
  signalised = light >= 0
  colour = log.light_colour[
      scene[signalised], frame[signalised], light[signalised]
  ]
  assert signalised.sum() > 5 and not (colour == cm.RED).any()


def test_lateral_offset_moves_from_the_old_lane_to_the_new():
  changes = lane_change.LaneChanges(
      origin=np.array([3, -1]),
      start_s=np.array([10.0, 0.0]),
      length=np.array([40.0, 1.0]),
      width=np.array([-3.5, 0.0]),
      count=np.array([1, 0]),
      cum_weights=np.zeros((1, 1)),
      step_draws=np.zeros((1, 2)),
  )
  s = np.array([10.0, 30.0, 50.0])
  offset = [lane_change.lateral_offset(changes, np.array([x, 5.0])) for x in s]
  assert offset[0][0][0] == -3.5 and offset[0][1][0] == 0.0  # starts level
  assert offset[1][0][0] == pytest.approx(-1.75)
  assert offset[1][1][0] > 0.0  # moving left, towards the new lane's centre
  assert offset[2][0][0] == 0.0 and offset[2][1][0] == 0.0
  assert all(o[0][1] == 0.0 and o[1][1] == 0.0 for o in offset)  # no change
