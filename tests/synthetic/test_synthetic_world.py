"""Behaviour of the simulated world, checked on its ground-truth logs.

Thirty short scenes on a small city: nobody collides with the ego, vehicles and
pedestrians do not collide, vehicles stay in lanes (junctions are covered by
connector lanes), pedestrians stay off the carriageway except on crosswalks,
and no vehicle crosses the stop line of a red light.
"""

import numpy as np
import pytest
from matplotlib import path as mpath
from scipy import spatial

from avplan_jax.synthetic.traffic import agent_types
from avplan_jax.synthetic.traffic import boxes
from avplan_jax.synthetic.city import city_builder
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.simulation import population
from avplan_jax.synthetic.simulation import simulator
from tests import log_overlaps

_SCENES = 30
_FRAMES = 100
_MOVING = (
    agent_types.CAR,
    agent_types.VAN,
    agent_types.TRUCK,
    agent_types.BUS,
    agent_types.CYCLIST,
)


@pytest.fixture(scope="module")
def world():
  return simulator.World.build(
      city_builder.generate_city_map(11, cm.MapParams(columns=6, rows=6))
  )


@pytest.fixture(scope="module")
def logs(world):
  out = []
  for start in range(0, _SCENES, 15):
    setups = [
        population.draw_scene(
            world.city, world.network, world.ped_network, world.starts, 5, i
        )
        for i in range(start, start + 15)
    ]
    out.append(simulator.simulate(world, setups, _FRAMES, warmup_frames=20))
  return out


def _scenes(logs):
  for log in logs:
    for s in range(log.ego_xy.shape[0]):
      yield log, s


def test_ego_never_overlaps_anyone(logs):
  checked = 0
  for log, s in _scenes(logs):
    hits, frame, obj = log_overlaps.ego_overlaps_nearby(
        log, s, np.array([4.87, 1.85])
    )
    assert not hits.any(), (
        s,
        frame[hits][:5],
        log.object_kind[s, obj[hits]][:5],
    )
    checked += len(frame)
  assert checked > 5_000  # plenty of neighbours were close enough to matter


def test_vehicles_and_pedestrians_never_overlap(logs):
  pairs_checked = 0
  for log, s in _scenes(logs):
    kind = log.object_kind[s]
    for f in range(0, _FRAMES):
      present = np.flatnonzero(
          log.object_present[s, f] & (kind != agent_types.CLUTTER)
      )
      extent = log.object_extent[s, present]
      pairs = boxes.overlapping_pairs(
          log.object_xy[s, f, present],
          log.object_yaw[s, f, present],
          extent[:, 0],
          extent[:, 1],
      )
      kinds = kind[present][pairs]
      # Pedestrians walk through each other here; parked cars never move.
      ignored = (kinds == agent_types.PEDESTRIAN).all(axis=1) | (
          kinds == agent_types.PARKED_CAR
      ).all(axis=1)
      bad = pairs[~ignored]
      assert len(bad) == 0, (s, f, kinds[~ignored][:5])
      pairs_checked += len(present)
  assert pairs_checked > 100_000


def _lane_paths(road_map):
  return [
      mpath.Path(np.concatenate([lane.left, lane.right[::-1]]))
      for lane in road_map.lanes
  ]


def _inside_any(paths, points, tolerance=0.0):
  """(n,) bool points (n, 2) inside one of the paths, or within `tolerance`."""
  inside = np.zeros(len(points), bool)
  for p in paths:
    lo, hi = p.vertices.min(axis=0) - 1.0, p.vertices.max(axis=0) + 1.0
    box = ((points >= lo) & (points <= hi)).all(axis=1) & ~inside
    if box.any():
      # Matplotlib's `radius` grows or shrinks the path with its orientation:
      # either sign within the tolerance counts.
      inside[box] = p.contains_points(
          points[box], radius=tolerance
      ) | p.contains_points(points[box], radius=-tolerance)
  return inside


def test_vehicles_on_lanes_pedestrians_on_sidewalks_or_crosswalks(world, logs):
  lanes = _lane_paths(world.city.road_map)
  crosswalks = [mpath.Path(c.polygon) for c in world.city.road_map.crosswalks]
  log = logs[0]
  frames = slice(0, _FRAMES, 10)
  kind = log.object_kind
  present = log.object_present[:, frames]
  xy = log.object_xy[:, frames]
  moving = present & np.isin(kind, _MOVING)[:, None]
  cars = xy[moving]
  assert len(cars) > 5000
  # A centre exactly at the end of a lane lies on two lanes' common edge.
  assert _inside_any(lanes, cars, tolerance=0.01).all()
  walkers = xy[present & (kind == agent_types.PEDESTRIAN)[:, None]]
  assert len(walkers) > 1000
  on_road = _inside_any(lanes, walkers)
  # A crosswalk ends at the kerb line, which a turning connector's outline may
  # overshoot by a few centimetres: a walker stepping off the kerb onto the
  # crossing is on it.
  on_crosswalk = _inside_any(crosswalks, walkers, tolerance=0.05)
  assert not (on_road & ~on_crosswalk).any()
  assert on_crosswalk.any()  # some walkers do cross
  parked = xy[present & (kind == agent_types.PARKED_CAR)[:, None]]
  assert len(parked) > 100 and not _inside_any(lanes, parked).any()


def _stop_lines(city):
  """Controlled lanes: light (n,), lane (n,), stop-line centre (n, 2) and the
  lane's unit direction (n, 2)."""
  controlled = np.flatnonzero(city.lane_light >= 0)
  lanes = [city.road_map.lanes[i] for i in controlled]
  end = np.array([0.5 * (l.left[-1] + l.right[-1]) for l in lanes])
  direction = np.array([l.left[-1] - l.left[0] for l in lanes])
  direction /= np.linalg.norm(direction, axis=1, keepdims=True)
  return city.lane_light[controlled], controlled, end, direction


def test_no_vehicle_crosses_a_red_stop_line(world, logs):
  city = world.city
  lanes = _lane_paths(city.road_map)
  light, lane, end, direction = _stop_lines(city)
  near_line = spatial.cKDTree(end)
  red_approaches = crossings_on_green = 0
  for log, s in _scenes(logs):
    moving = np.isin(log.object_kind[s], _MOVING)
    yaw = log.object_yaw[s]
    half = 0.5 * log.object_extent[s, :, 0]
    front = log.object_xy[s] + np.stack([np.cos(yaw), np.sin(yaw)], -1) * (
        half[None, :, None]
    )
    # Vehicle-frames with a next frame, paired with the stop lines within 15 m.
    f, o = np.nonzero(
        (log.object_present[s] & moving)[:-1] & log.object_present[s, 1:]
    )
    hits = near_line.query_ball_point(front[f, o], 15.0)
    count = np.array([len(h) for h in hits])
    row = np.repeat(np.arange(len(f)), count)
    k = np.concatenate(hits).astype(int) if len(row) else np.zeros(0, int)
    f, o = f[row], o[row]
    in_lane = np.zeros(len(k), bool)
    for line in np.unique(k):
      mine = k == line
      in_lane[mine] = lanes[lane[line]].contains_points(
          log.object_xy[s, f[mine], o[mine]]
      )
    f, o, k = f[in_lane], o[in_lane], k[in_lane]
    ahead = np.einsum("nd,nd->n", front[f, o] - end[k], direction[k])
    ahead_next = np.einsum("nd,nd->n", front[f + 1, o] - end[k], direction[k])
    before = ahead < 0.0  # the front bumper has not reached the line
    crossed = before & (ahead_next >= 0.0)
    colour = log.light_colour[s, f, light[k]]
    red = colour == cm.RED
    assert not (crossed & red).any(), (
        s,
        light[k][crossed & red],
        f[crossed & red],
    )
    red_approaches += int((before & red).sum())
    crossings_on_green += int((crossed & (colour == cm.GREEN)).sum())
  assert red_approaches > 1000 and crossings_on_green > 20


def test_the_ego_drives_and_stops(logs):
  travelled = np.concatenate(
      [
          np.linalg.norm(np.diff(log.ego_xy, axis=1), axis=-1).sum(axis=1)
          for log in logs
      ]
  )
  assert (travelled > 20.0).mean() > 0.6  # most scenes move on
  speed = np.concatenate([log.ego_speed.ravel() for log in logs])
  assert speed.max() < 20.0 and (speed < 0.3).any()


def test_near_ego_density_and_mix_like_a_city_centre(logs):
  # Ground truth around the ego (perception then hides some): L5's AV keeps
  # ~12 agents within 40 m, cars ~90 % of them, pedestrians ~5 %, cyclists few.
  within = {40.0: 0, 100.0: 0}
  by_kind = np.zeros(agent_types.NUM_KINDS)
  frames = 0
  for log in logs:
    distance = np.linalg.norm(log.object_xy - log.ego_xy[:, :, None], axis=-1)
    road_user = (
        log.object_present & (log.object_kind != agent_types.CLUTTER)[:, None]
    )
    for band in within:
      within[band] += (road_user & (distance < band)).sum()
    near = road_user & (distance < 100.0)
    by_kind += np.bincount(
        np.broadcast_to(log.object_kind[:, None], near.shape)[near],
        minlength=agent_types.NUM_KINDS,
    )
    frames += log.ego_xy.shape[0] * log.ego_xy.shape[1]
  assert 9.0 < within[40.0] / frames < 20.0
  assert within[100.0] / frames > 25.0
  share = by_kind / by_kind.sum()
  assert share[agent_types.CAR] + share[agent_types.PARKED_CAR] > 0.8
  assert 0.03 < share[agent_types.PEDESTRIAN] < 0.12
  assert share[agent_types.CYCLIST] > 0.002
