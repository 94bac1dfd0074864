"""Runs a batch of scenes: traffic, pedestrians and the expert, step by step.

All scenes of a batch share the city and are stepped together (numpy over scenes x
agents). A warm-up lets queues and light phases settle before the first logged
frame. The log holds the ground truth of every frame: the ego, every object of the
scene (moving vehicles, pedestrians, parked cars, clutter) and the lights.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.synthetic import agent_types
from avplan_jax.synthetic import city_map as cm
from avplan_jax.synthetic import expert
from avplan_jax.synthetic import network as net_lib
from avplan_jax.synthetic import pedestrians as peds_lib
from avplan_jax.synthetic import population
from avplan_jax.synthetic import signals
from avplan_jax.synthetic import traffic

ARRIVAL_SLOTS = 160  # vehicle slots per scene kept for arrivals
OBJECT_GROUP = 1_000_000  # object keys: vehicles, pedestrians, parked, clutter


@dataclasses.dataclass
class World:
  """The city compiled for simulation."""

  city: cm.CityMap
  network: net_lib.LaneNetwork
  ped_network: peds_lib.PedestrianNetwork
  starts: np.ndarray  # lanes an ego may start on

  @classmethod
  def build(cls, city: cm.CityMap) -> "World":
    network = net_lib.build_network(city)
    return cls(city, network, peds_lib.build_pedestrian_network(city),
               population.start_lanes(city, network))


@dataclasses.dataclass
class SimLog:
  """Ground truth of S scenes over F frames; O objects per scene (padded).

  Objects are, in order: vehicle slots 1..A-1, pedestrians, parked cars, clutter.

  Attributes:
    ego_xy: (S, F, 2) world [m]; ego_yaw, ego_speed, ego_accel: (S, F).
    ego_reason: (S, F) int8 `traffic.REASONS` index binding the ego's motion
      from frame f to f + 1.
    object_xy: (S, F, O, 2) float64 [m]; object_yaw: (S, F, O) float32.
    object_velocity: (S, F, O, 2) float32 [m/s].
    object_present: (S, F, O) bool the object exists at that frame.
    object_kind: (S, O) int8 `agent_types` kind; object_extent: (S, O, 3).
    object_key: (S, O) int64 identity of the object within its scene, the same
      whatever the batch's padding (group * OBJECT_GROUP + index in group).
    light_colour: (S, F, NT) int8 `city_map` colour.
  """

  ego_xy: np.ndarray
  ego_yaw: np.ndarray
  ego_speed: np.ndarray
  ego_accel: np.ndarray
  ego_reason: np.ndarray
  object_xy: np.ndarray
  object_yaw: np.ndarray
  object_velocity: np.ndarray
  object_present: np.ndarray
  object_kind: np.ndarray
  object_extent: np.ndarray
  object_key: np.ndarray
  light_colour: np.ndarray


def _pad_stack(arrays, width, fill=0.0, dtype=np.float64):
  """Stacks per-scene arrays (n_i, ...) into (S, width, ...), padding with fill."""
  tail = arrays[0].shape[1:]
  out = np.full((len(arrays), width) + tail, fill, dtype)
  for i, a in enumerate(arrays):
    out[i, :len(a)] = a
  return out


def _initial_vehicles(world: World, setups, slots: int):
  network = world.network
  num_scenes = len(setups)
  veh = traffic.empty_vehicles(num_scenes * slots)
  keys = np.array([s.scene_key for s in setups], np.int64)
  ego_route = np.stack([s.ego_route for s in setups])
  entry_scene = np.concatenate([np.full(len(s.entry_lanes), i, np.int32)
                                for i, s in enumerate(setups)])
  entry_lane = np.concatenate([s.entry_lanes for s in setups]).astype(np.int32)
  context = traffic.TrafficContext(
      network=network, slots=slots, scene_key=keys,
      region=np.stack([s.region for s in setups]),
      entry_scene=entry_scene, entry_lane=entry_lane,
      arrival_rate=np.array([s.arrival_rate for s in setups]),
      capacity=np.array([1 + len(s.vehicle_lane) + ARRIVAL_SLOTS
                         for s in setups]),
      ego_route=ego_route,
      ego_route_next=np.full(num_scenes, traffic.ROUTE, np.int64))
  ego = np.arange(num_scenes) * slots + expert.EGO_SLOT
  traffic.fill_slots(veh, context, ego, ego_route[:, :traffic.ROUTE],
                     np.array([s.ego_s for s in setups]),
                     np.array([s.ego_v for s in setups]),
                     np.full(num_scenes, agent_types.EGO, np.int8))
  next_slot = np.zeros(num_scenes, np.int64)
  for i, setup in enumerate(setups):
    n = len(setup.vehicle_lane)
    index = i * slots + 1 + np.arange(n)
    route = traffic.plan_routes(context, index, setup.vehicle_lane)
    traffic.fill_slots(veh, context, index, route, setup.vehicle_s,
                       setup.vehicle_v, setup.vehicle_kind)
    next_slot[i] = 1 + n
  return veh, context, next_slot


def _initial_pedestrians(world: World, setups, slots: int):
  def stack(name, fill=0.0, dtype=np.float64):
    return _pad_stack([getattr(s, name) for s in setups], slots, fill,
                      dtype).reshape((len(setups) * slots,)
                                     + getattr(setups[0], name).shape[1:])
  edge = stack("ped_edge", 0, np.int32)
  active = _pad_stack([np.ones(len(s.ped_edge), bool) for s in setups], slots,
                      False, bool).ravel()
  size = stack("ped_size")
  m = len(edge)
  return peds_lib.Pedestrians(
      active=active, edge=edge, u=stack("ped_u"),
      direction=stack("ped_direction", 1.0), speed=stack("ped_speed"),
      lateral=stack("ped_lateral"), waiting=np.zeros(m, bool),
      next_edge=np.full(m, -1, np.int32), choices=np.zeros(m, np.int32),
      yaw=np.zeros(m), length=size[:, 0], width=size[:, 1], height=size[:, 2])


def simulate(world: World, setups: list[population.SceneSetup],
             num_frames: int, warmup_frames: int = 50) -> SimLog:
  """Simulates scenes from their setups; logs `num_frames` after the warm-up."""
  city, network = world.city, world.network
  num_scenes = len(setups)
  most_vehicles = max(len(s.vehicle_lane) for s in setups)
  slots = 1 + most_vehicles + ARRIVAL_SLOTS
  ped_slots = max(1, max(len(s.ped_edge) for s in setups))
  veh, context, next_slot = _initial_vehicles(world, setups, slots)
  peds = _initial_pedestrians(world, setups, ped_slots)
  style = expert.draw_styles(context.scene_key)
  expert.apply_style(veh, style, slots)
  clock = np.array([s.clock_s for s in setups])
  ego = np.arange(num_scenes) * slots + expert.EGO_SLOT
  others = np.delete(np.arange(slots), expert.EGO_SLOT)

  statics = [(s.parked_xy, s.parked_yaw, s.parked_size, agent_types.PARKED_CAR)
             for s in setups]
  clutter = [(s.clutter_xy, s.clutter_yaw, s.clutter_size, agent_types.CLUTTER)
             for s in setups]
  num_parked = max(1, max(len(s.parked_yaw) for s in setups))
  num_clutter = max(1, max(len(s.clutter_yaw) for s in setups))
  num_objects = len(others) + ped_slots + num_parked + num_clutter
  log = SimLog(
      ego_xy=np.zeros((num_scenes, num_frames, 2)),
      ego_yaw=np.zeros((num_scenes, num_frames)),
      ego_speed=np.zeros((num_scenes, num_frames)),
      ego_accel=np.zeros((num_scenes, num_frames)),
      ego_reason=np.zeros((num_scenes, num_frames), np.int8),
      object_xy=np.zeros((num_scenes, num_frames, num_objects, 2)),
      object_yaw=np.zeros((num_scenes, num_frames, num_objects), np.float32),
      object_velocity=np.zeros((num_scenes, num_frames, num_objects, 2),
                               np.float32),
      object_present=np.zeros((num_scenes, num_frames, num_objects), bool),
      object_kind=np.zeros((num_scenes, num_objects), np.int8),
      object_extent=np.zeros((num_scenes, num_objects, 3), np.float32),
      object_key=np.broadcast_to(np.concatenate([
          others, OBJECT_GROUP + np.arange(ped_slots),
          2 * OBJECT_GROUP + np.arange(num_parked),
          3 * OBJECT_GROUP + np.arange(num_clutter)]),
                                 (num_scenes, num_objects)).copy(),
      light_colour=np.zeros((num_scenes, num_frames, len(city.light_junction)),
                            np.int8))
  first_ped = len(others)
  first_parked = first_ped + ped_slots
  first_clutter = first_parked + num_parked
  for i, (group, first, width) in enumerate(
      [(statics, first_parked, num_parked), (clutter, first_clutter,
                                            num_clutter)]):
    for s, (xy, yaw, size, kind) in enumerate(group):
      n = len(yaw)
      log.object_xy[s, :, first:first + n] = xy
      log.object_yaw[s, :, first:first + n] = yaw
      log.object_present[s, :, first:first + n] = True
      log.object_kind[s, first:first + n] = kind
      log.object_extent[s, first:first + n] = size
  log.object_kind[:, first_ped:first_parked] = agent_types.PEDESTRIAN
  log.object_extent[:, first_ped:first_parked] = np.stack(
      [peds.length, peds.width, peds.height], -1).reshape(num_scenes, ped_slots, 3)

  num_crosswalks = len(city.road_map.crosswalks)
  for step in range(warmup_frames + num_frames):
    time_s = clock + step * traffic.DT
    colours = signals.light_colours(city, time_s)
    walk = signals.walk_allowed(city, time_s)
    veh.lateral[ego] = expert.lane_offset(style, step * traffic.DT)
    positions = traffic.LanePositions(veh, network.num_lanes, slots)
    offsets = traffic.route_offsets(veh, network)
    table = traffic.crossing_table(veh, network, offsets)
    committed = traffic.committed_crossings(veh, table, num_scenes,
                                            num_crosswalks, slots)
    peds_lib.step_pedestrians(peds, world.ped_network, context.scene_key,
                              ped_slots, walk, committed, traffic.DT)
    hull = peds_lib.crossing_hull(peds, world.ped_network, num_scenes,
                                  num_crosswalks, ped_slots)
    frame = step - warmup_frames
    if frame >= 0:
      _record(log, frame, veh, peds, world, slots, ped_slots, others, colours)
    traffic.step_vehicles(veh, context, colours, hull, step, positions, offsets,
                          table)
    if frame >= 0:
      log.ego_reason[:, frame] = veh.reason[ego]
      log.ego_accel[:, frame] = veh.accel[ego]
    positions = traffic.LanePositions(veh, network.num_lanes, slots)
    traffic.spawn_arrivals(veh, context, positions, next_slot, step)
  return log


AXLE_FRACTION = 0.3  # axles sit this fraction of the length from the centre


def _path_point(veh: traffic.Vehicles, network: net_lib.LaneNetwork,
                along: np.ndarray, lateral: np.ndarray):
  """World points `along` (N,) metres from each centre along its path.

  Beyond the current lane's end the next route lane is used; before its start,
  the lane the vehicle came from (or the current lane's first point).
  """
  lane, s = veh.route[:, 0], veh.s + along
  length = network.length[lane]
  ahead = s > length
  behind = (s < 0.0) & (veh.prev_lane >= 0)
  prev = np.maximum(veh.prev_lane, 0)
  use_lane = np.where(ahead, veh.route[:, 1], np.where(behind, prev, lane))
  use_s = np.where(ahead, s - length,
                   np.where(behind, network.length[prev] + s, np.maximum(s, 0.0)))
  return net_lib.lane_pose(network, use_lane, use_s, lateral)


def vehicle_poses(veh: traffic.Vehicles, network: net_lib.LaneNetwork):
  """World centre xy (N, 2) and body yaw (N,) of vehicles.

  The body lies along the chord between its axles, which both follow the lane
  path (so on a bend the body cuts slightly inside, as real vehicles do, rather
  than sticking out tangentially). Lateral offsets are clipped to the lane.
  """
  lane = veh.route[:, 0]
  room = np.maximum(0.5 * (network.width[lane] - veh.width) - 0.15, 0.0)
  lateral = np.clip(veh.lateral, -room, room)
  axle = AXLE_FRACTION * veh.length
  front, _ = _path_point(veh, network, axle, lateral)
  rear, _ = _path_point(veh, network, -axle, lateral)
  chord = front - rear
  return 0.5 * (front + rear), np.arctan2(chord[:, 1], chord[:, 0])


def _record(log, frame, veh, peds, world, slots, ped_slots, others, colours):
  num_scenes = log.ego_xy.shape[0]
  xy, yaw = vehicle_poses(veh, world.network)
  xy = xy.reshape(num_scenes, slots, 2)
  yaw = yaw.reshape(num_scenes, slots)
  speed = veh.v.reshape(num_scenes, slots)
  active = veh.active.reshape(num_scenes, slots)
  log.ego_xy[:, frame] = xy[:, expert.EGO_SLOT]
  log.ego_yaw[:, frame] = yaw[:, expert.EGO_SLOT]
  log.ego_speed[:, frame] = speed[:, expert.EGO_SLOT]
  n = len(others)
  log.object_xy[:, frame, :n] = xy[:, others]
  log.object_yaw[:, frame, :n] = yaw[:, others]
  heading = np.stack([np.cos(yaw[:, others]), np.sin(yaw[:, others])], -1)
  log.object_velocity[:, frame, :n] = heading * speed[:, others, None]
  log.object_present[:, frame, :n] = active[:, others]
  # Arrivals fill new slots during the scene: a slot's kind and size are known
  # once it is active (slots are never reused).
  kinds = veh.kind.reshape(num_scenes, slots)[:, others]
  log.object_kind[:, :n] = np.where(active[:, others], kinds,
                                    log.object_kind[:, :n])
  extent = np.stack([veh.length, veh.width, veh.height], -1).reshape(
      num_scenes, slots, 3)[:, others]
  log.object_extent[:, :n] = np.where(active[:, others, None], extent,
                                      log.object_extent[:, :n])
  ped_xy, ped_yaw = peds_lib.pedestrian_poses(peds, world.ped_network)
  walking = ~peds.waiting & (peds.speed > 0)
  ped_velocity = np.stack([np.cos(ped_yaw), np.sin(ped_yaw)], -1) * (
      peds.speed * walking)[:, None]
  p0 = n
  p1 = n + ped_slots
  log.object_xy[:, frame, p0:p1] = ped_xy.reshape(num_scenes, ped_slots, 2)
  log.object_yaw[:, frame, p0:p1] = ped_yaw.reshape(num_scenes, ped_slots)
  log.object_velocity[:, frame, p0:p1] = ped_velocity.reshape(
      num_scenes, ped_slots, 2)
  log.object_present[:, frame, p0:p1] = peds.active.reshape(num_scenes, ped_slots)
  log.light_colour[:, frame] = colours
