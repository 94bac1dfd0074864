"""What a scene starts with: where the ego drives, and who is around.

A scene is simulated only in a region around the ego's planned route (every street
lane within `REGION_M` of it, and the connectors between such lanes). Vehicles
arrive at the region's entry lanes and leave it at its exits; both happen at least
`REGION_M` - 35 m (one junction) from the route, beyond the perception range, so
nobody pops in or out in view.

Each scene draws its own busyness: the mean free gap between vehicles, the arrival
rate, how full the kerbside parking is, how many pedestrians walk and how much
street clutter (bins, poles, boxes: the UNKNOWN objects) stands on the sidewalks.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax import host_geometry
from avplan_jax.synthetic.traffic import agent_types
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.simulation import expert
from avplan_jax.synthetic.traffic import network as net_lib
from avplan_jax.synthetic.traffic import pedestrians as peds_lib
from avplan_jax.synthetic.traffic import signals

REGION_M = 190.0
ROUTE_REACH_M = 520.0  # the most an ego can drive in warm-up plus one scene
START_MARGIN_M = 170.0  # ego starts this far inside the map's bounding box
# Walkers keep within this of the sidewalk's middle line (kerb + 1.75 m), which
# leaves the kerbside strip (up to kerb + 0.7 m) to the clutter.
WALK_BAND_M = 0.6
# Busyness, drawn per scene in these ranges: city-centre traffic of a few
# hundred vehicles per lane and hour (a free gap of tens of metres between
# cars, 90-220 arrivals per entry lane and hour), kerbs a third parked up, a
# pedestrian every ~120-280 m of sidewalk.
MEAN_GAP_M = (45.0, 120.0)  # mean free gap between initial vehicles on a lane
ARRIVAL_RATE = (0.025, 0.06)  # arrivals per entry lane per second
PARKING_FILL = (0.2, 0.55)  # fraction of kerbside parking places taken
PEDESTRIAN_SPACING_M = (120.0, 280.0)  # sidewalk length per pedestrian


@dataclasses.dataclass
class SceneSetup:
  """The initial state of one scene (arrays over that scene's own agents).

  Attributes:
    scene_key: random key of the scene.
    clock_s: time on the signal clock at the start of the warm-up [s].
    ego_route: (ROUTE_LANES,) planned lanes; ego_s, ego_v: start on route[0].
    region: (NL,) bool simulated lanes; entry_lanes: (E,) arrival lanes.
    arrival_rate: arrivals per entry lane per second.
    vehicle_lane, vehicle_s, vehicle_v, vehicle_kind: (n,) initial traffic.
    parked_xy (k, 2), parked_yaw (k,), parked_size (k, 3): kerbside cars.
    clutter_xy (c, 2), clutter_yaw (c,), clutter_size (c, 3): street clutter.
    ped_edge, ped_u, ped_direction, ped_speed, ped_lateral: (m,) pedestrians;
      ped_size (m, 3).
  """

  scene_key: int
  clock_s: float
  ego_route: np.ndarray
  ego_s: float
  ego_v: float
  region: np.ndarray
  entry_lanes: np.ndarray
  arrival_rate: float
  vehicle_lane: np.ndarray
  vehicle_s: np.ndarray
  vehicle_v: np.ndarray
  vehicle_kind: np.ndarray
  parked_xy: np.ndarray
  parked_yaw: np.ndarray
  parked_size: np.ndarray
  clutter_xy: np.ndarray
  clutter_yaw: np.ndarray
  clutter_size: np.ndarray
  ped_edge: np.ndarray
  ped_u: np.ndarray
  ped_direction: np.ndarray
  ped_speed: np.ndarray
  ped_lateral: np.ndarray
  ped_size: np.ndarray


def scene_key(seed: int, scene_index: int) -> int:
  """The int64 random key of a scene of a dataset."""
  return int(counter_random.hash_keys(seed, scene_index).astype(np.int64))


def start_lanes(city: cm.CityMap, network: net_lib.LaneNetwork) -> np.ndarray:
  """Street lanes far enough inside the map for a whole scene's region."""
  low, high = city.junction_position.min(axis=0), city.junction_position.max(0)
  margin = np.minimum(START_MARGIN_M, 0.3 * (high - low))  # small test maps
  low, high = low + margin, high - margin
  middle = network.centre[np.arange(network.num_lanes), network.num_points // 2]
  inside = ((middle > low) & (middle < high)).all(axis=1)
  return np.flatnonzero(inside & (network.kind == cm.SEGMENT))


def _route_points(network, route, start_s, reach) -> np.ndarray:
  """(M, 2) points every ~5 m along the route from start_s for `reach` metres."""
  points, travelled = [], -start_s
  for lane in route:
    n = network.num_points[lane]
    pts = network.centre[lane, :n:5]
    arc = travelled + np.arange(0, n, 5) * network.spacing[lane]
    points.append(pts[(arc >= -5.0) & (arc <= reach)])
    travelled += network.length[lane]
    if travelled > reach:
      break
  return np.concatenate(points)


def _segment_distance(points, a, b) -> np.ndarray:
  """(L,) distance from each segment a-b (L, 2) to the nearest of points (M, 2)."""
  abx, aby = (b - a)[:, 0], (b - a)[:, 1]
  px = points[:, 0, None] - a[None, :, 0]  # (M, L)
  py = points[:, 1, None] - a[None, :, 1]
  t = np.clip(
      (px * abx + py * aby) / np.maximum(abx * abx + aby * aby, 1e-9), 0.0, 1.0
  )
  dx, dy = px - t * abx, py - t * aby
  return np.sqrt((dx * dx + dy * dy).min(axis=0))


def _may_be_near(
    low: np.ndarray, high: np.ndarray, points: np.ndarray, reach: float
) -> np.ndarray:
  """(L,) bool boxes [low, high] (L, 2) that may come within `reach` of points
  (M, 2): false only where the box is farther than that from the points' box,
  so exact distances need only be computed for the rest."""
  gap = np.maximum(
      np.maximum(low - points.max(axis=0), points.min(axis=0) - high), 0.0
  )
  return np.hypot(gap[:, 0], gap[:, 1]) <= reach + 1.0


def region_of(network: net_lib.LaneNetwork, route_points: np.ndarray):
  """(NL,) bool simulated lanes and (E,) entry lanes around route points (M, 2)."""
  segment = network.kind == cm.SEGMENT
  lanes = np.arange(network.num_lanes)
  start = network.centre[lanes, 0]
  end = network.centre[lanes, network.num_points - 1]
  near = np.flatnonzero(
      segment
      & _may_be_near(
          np.minimum(start, end), np.maximum(start, end), route_points, REGION_M
      )
  )
  region = np.zeros(network.num_lanes, bool)
  region[near] = (
      _segment_distance(route_points, start[near], end[near]) < REGION_M
  )
  connector = ~segment
  pred = network.predecessors[:, 0]
  succ = network.successors[:, 0]
  region |= (
      connector & region[np.maximum(pred, 0)] & region[np.maximum(succ, 0)]
  )
  preds = network.predecessors
  outside_pred = ((preds >= 0) & ~region[np.maximum(preds, 0)]).any(axis=1)
  entries = np.flatnonzero(region & segment & outside_pred)
  return region, entries


def _traffic(rng, network, region, ego_lane, ego_s, mean_gap):
  lanes = np.flatnonzero(region & (network.kind == cm.SEGMENT))
  length = network.length[lanes]
  k = int(np.ceil(length.max() / 6.0)) + 1
  mix = np.cumsum(agent_types.VEHICLE_MIX)
  kinds = np.array(agent_types.VEHICLE_KINDS)[
      np.minimum(
          (rng.random((len(lanes), k))[..., None] >= mix).sum(-1), len(mix) - 1
      )
  ]
  kinds = np.where(
      (kinds == agent_types.CYCLIST) & ~network.outermost[lanes][:, None],
      agent_types.CAR,
      kinds,
  )
  longest = agent_types.SIZE_HIGH[kinds, 0]
  gaps = 2.5 + rng.exponential(mean_gap, (len(lanes), k))
  # Front bumpers measured back from the stop line.
  first = rng.uniform(1.0, 1.0 + mean_gap, len(lanes))
  front = first[:, None] + np.concatenate(
      [np.zeros((len(lanes), 1)), np.cumsum((longest + gaps)[:, :-1], axis=1)],
      axis=1,
  )
  centre_s = length[:, None] - front - 0.5 * longest
  valid = centre_s - 0.5 * longest > 2.0
  lane = np.broadcast_to(lanes[:, None], centre_s.shape)
  near_ego = (lane == ego_lane) & (np.abs(centre_s - ego_s) < 22.0)
  valid &= ~near_ego
  speed = network.speed_limit[lane] * rng.uniform(0.2, 0.8, centre_s.shape)
  return (
      lane[valid],
      centre_s[valid],
      speed[valid],
      kinds[valid].astype(np.int8),
  )


def _kerbside(rng, network, region, fill, kind, spacing_fn, lateral_fn, margin):
  """Static objects along kerb lanes: xy (k, 2), yaw (k,), size (k, 3).

  lateral_fn(lanes (k,), sizes (k, 3)) gives each object's offset from its lane
  centre.
  """
  lanes = np.flatnonzero(region & network.outermost)
  if len(lanes) == 0:
    return np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3))
  length = network.length[lanes]
  k = int(np.ceil(length.max() / 4.0)) + 1
  spacing = spacing_fn((len(lanes), k))
  along = margin + np.concatenate(
      [np.zeros((len(lanes), 1)), np.cumsum(spacing[:, :-1], axis=1)], axis=1
  )
  keep = (along < length[:, None] - margin) & (rng.random(along.shape) < fill)
  lane = np.broadcast_to(lanes[:, None], along.shape)[keep]
  s = along[keep]
  size = agent_types.draw_sizes(rng, np.full(len(s), kind))
  xy, yaw = net_lib.lane_pose(network, lane, s, lateral_fn(lane, size))
  yaw = yaw + rng.normal(0.0, 0.03, len(s))
  return xy, yaw, size


def _pedestrians(rng, ped_network, route_points, spacing):
  edges = np.flatnonzero(ped_network.crosswalk < 0)
  middle = ped_network.points[edges, 1]
  near = _may_be_near(middle, middle, route_points, REGION_M)
  edges, middle = edges[near], middle[near]
  distance = host_geometry.length_np(middle[:, None] - route_points[None]).min(
      1
  )
  edges = edges[distance < REGION_M]
  count = rng.poisson(ped_network.length[edges] / spacing)
  edge = np.repeat(edges, count)
  m = len(edge)
  u = rng.random(m) * ped_network.length[edge]
  direction = np.where(rng.random(m) < 0.5, 1.0, -1.0)
  speed = np.where(rng.random(m) < 0.12, 0.0, rng.uniform(1.0, 1.6, m))
  lateral = rng.uniform(-WALK_BAND_M, WALK_BAND_M, m)
  size = agent_types.draw_sizes(rng, np.full(m, agent_types.PEDESTRIAN))
  return edge, u, direction, speed, lateral, size


CLOCK_SPAN_S = 3600.0  # scene clocks are drawn within this [s]


def _clock(
    rng, city, network, start_lane: int, ego_s: float, ego_v: float
) -> float:
  """The signal clock at the start of the warm-up [s].

  A scene is a stretch of a longer drive: an ego that starts moving has come
  through the junction behind it, so where that approach has a light, the
  clock is drawn such that the ego passed its stop line on green (at its start
  speed, along one of the connectors into its start lane, drawn by how often
  each movement is driven).
  """
  preds = network.predecessors[start_lane]
  preds = preds[preds >= 0]
  if len(preds) == 0:
    return float(rng.uniform(0.0, CLOCK_SPAN_S))
  # Mostly straight on, as drives go (`city_map.MOVEMENT_WEIGHT`).
  weights = np.array(
      [cm.MOVEMENT_WEIGHT[int(network.movement[c])] for c in preds]
  )
  connector = int(
      preds[
          np.searchsorted(
              np.cumsum(weights), rng.random() * weights.sum(), side="right"
          )
      ]
  )
  light = network.light[network.predecessors[connector, 0]]
  if light < 0:
    return float(rng.uniform(0.0, CLOCK_SPAN_S))
  start, green, cycle = signals.green_window(city, int(light))
  passed = (
      start
      + cycle * rng.integers(1, int(CLOCK_SPAN_S // cycle))
      + rng.uniform(0.0, green)
  )
  return float(passed + (network.length[connector] + ego_s) / ego_v)


def draw_scene(
    city: cm.CityMap,
    network: net_lib.LaneNetwork,
    ped_network: peds_lib.PedestrianNetwork,
    starts: np.ndarray,
    seed: int,
    scene_index: int,
) -> SceneSetup:
  """The initial state of scene `scene_index` of the dataset with `seed`."""
  key = scene_key(seed, scene_index)
  rng = np.random.default_rng([seed & 0xFFFFFFFF, scene_index, 0x706F70])
  weights = expert.road_weights(network, starts)
  start_lane = int(
      starts[
          np.searchsorted(
              np.cumsum(weights), rng.random() * weights.sum(), side="right"
          )
      ]
  )
  route = expert.plan_route(network, key, start_lane)
  ego_s = float(rng.uniform(0.1, 0.6) * network.length[start_lane])
  ego_v = float(rng.uniform(0.5, 0.95) * network.speed_limit[start_lane])
  clock_s = _clock(rng, city, network, start_lane, ego_s, ego_v)
  points = _route_points(network, route, ego_s, ROUTE_REACH_M)
  region, entries = region_of(network, points)
  region[route] = True  # the ego never leaves its region

  mean_gap = rng.uniform(*MEAN_GAP_M)
  vehicles = _traffic(rng, network, region, start_lane, ego_s, mean_gap)
  parked = _kerbside(
      rng,
      network,
      region & network.parking,
      rng.uniform(*PARKING_FILL),
      agent_types.PARKED_CAR,
      lambda shape: rng.uniform(5.9, 7.5, shape),
      lambda lane, size: -(
          0.5 * network.width[lane]
          + 0.5 * cm.PARKING_STRIP_M
          + rng.uniform(-0.1, 0.1, len(lane))
      ),
      margin=10.0,
  )
  # Clutter stands on the sidewalk by the kerb, clear of the walkers' band.
  clutter = _kerbside(
      rng,
      network,
      region,
      rng.uniform(0.04, 0.12),
      agent_types.CLUTTER,
      lambda shape: rng.uniform(6.0, 20.0, shape),
      lambda lane, size: -(
          0.5 * network.width[lane]
          + np.where(network.parking[lane], cm.PARKING_STRIP_M, cm.SHOULDER_M)
          + 0.1
          + 0.5 * size[:, 1]
      ),
      margin=3.0,
  )
  pedestrians = _pedestrians(
      rng, ped_network, points, rng.uniform(*PEDESTRIAN_SPACING_M)
  )
  return SceneSetup(
      scene_key=key,
      clock_s=clock_s,
      ego_route=route,
      ego_s=ego_s,
      ego_v=ego_v,
      region=region,
      entry_lanes=entries,
      arrival_rate=float(rng.uniform(*ARRIVAL_RATE)),
      vehicle_lane=vehicles[0],
      vehicle_s=vehicles[1],
      vehicle_v=vehicles[2],
      vehicle_kind=vehicles[3],
      parked_xy=parked[0],
      parked_yaw=parked[1],
      parked_size=parked[2],
      clutter_xy=clutter[0],
      clutter_yaw=clutter[1],
      clutter_size=clutter[2],
      ped_edge=pedestrians[0],
      ped_u=pedestrians[1],
      ped_direction=pedestrians[2],
      ped_speed=pedestrians[3],
      ped_lateral=pedestrians[4],
      ped_size=pedestrians[5],
  )
