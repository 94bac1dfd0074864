"""Runs a batch of scenes: traffic, pedestrians and the expert, step by step.

All scenes of a batch share the city and are stepped together (numpy over scenes x
agents). A warm-up lets queues and light phases settle before the first logged
frame. The log holds the ground truth of every frame: the ego, every object of the
scene (moving vehicles, pedestrians, parked cars, clutter) and the lights.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.synthetic.traffic import agent_types
from avplan_jax.synthetic.traffic import arrivals
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.traffic import crosswalks
from avplan_jax.synthetic.simulation import expert
from avplan_jax.synthetic.simulation import lane_change
from avplan_jax.synthetic.traffic import leaders
from avplan_jax.synthetic.traffic import network as net_lib
from avplan_jax.synthetic.traffic import pedestrians as peds_lib
from avplan_jax.synthetic.simulation import population
from avplan_jax.synthetic.traffic import signals
from avplan_jax.synthetic.traffic import traffic
from avplan_jax.synthetic.traffic import vehicles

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
    return cls(
        city,
        network,
        peds_lib.build_pedestrian_network(city),
        population.start_lanes(city, network),
    )


@dataclasses.dataclass
class SimLog:
  """Ground truth of S scenes over F frames; O objects per scene (padded).

  Objects are, in order: vehicle slots 1..V (V: the highest slot any scene of
  the batch logged), pedestrians, parked cars, clutter. Per-frame arrays are
  views of frame-major (F, S, ...) storage.

  Attributes:
    ego_xy: (S, F, 2) world [m]; ego_yaw, ego_speed, ego_accel: (S, F).
    ego_reason: (S, F) int8 `vehicles.REASONS` index binding the ego's motion
      from frame f to f + 1.
    ego_lane: (S, F) int32 the lane the ego is on.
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
  ego_lane: np.ndarray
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
    out[i, : len(a)] = a
  return out


def _initial_vehicles(world: World, setups, num_steps: int):
  """The egos (rows 0..S-1) and the initial traffic of each scene."""
  network = world.network
  num_scenes = len(setups)
  keys = np.array([s.scene_key for s in setups], np.int64)
  ego_route = np.stack([s.ego_route for s in setups])
  entry_scene = np.concatenate(
      [np.full(len(s.entry_lanes), i, np.int64) for i, s in enumerate(setups)]
  )
  entry_lane = np.concatenate([s.entry_lanes for s in setups]).astype(np.int32)
  capacity = np.array([1 + len(s.vehicle_lane) + ARRIVAL_SLOTS for s in setups])
  rate = np.array([s.arrival_rate for s in setups])
  context = vehicles.TrafficContext(
      network=network,
      scene_key=keys,
      region=np.stack([s.region for s in setups]),
      entry_scene=entry_scene,
      entry_lane=entry_lane,
      arrival_rate=rate,
      arrivals=arrivals.arrival_steps(
          keys, entry_scene, entry_lane, rate, num_steps
      ),
      capacity=capacity,
      ego_route=ego_route,
      ego_route_next=np.full(num_scenes, vehicles.ROUTE, np.int64),
      draws=vehicles.slot_draws(keys, int(capacity.max())),
      lane_changes=lane_change.no_changes(network, keys, num_steps),
  )
  scenes = np.arange(num_scenes)
  veh = arrivals.new_vehicles(
      context,
      scenes,
      np.full(num_scenes, expert.EGO_SLOT),
      ego_route[:, : vehicles.ROUTE],
      np.array([s.ego_s for s in setups]),
      np.array([s.ego_v for s in setups]),
      np.full(num_scenes, agent_types.EGO, np.int8),
  )
  scene = np.concatenate(
      [np.full(len(s.vehicle_lane), i) for i, s in enumerate(setups)]
  )
  slot = np.concatenate([1 + np.arange(len(s.vehicle_lane)) for s in setups])
  lane = np.concatenate([s.vehicle_lane for s in setups])
  traffic_rows = arrivals.new_vehicles(
      context,
      scene,
      slot,
      arrivals.plan_routes(context, scene, slot, lane),
      np.concatenate([s.vehicle_s for s in setups]),
      np.concatenate([s.vehicle_v for s in setups]),
      np.concatenate([s.vehicle_kind for s in setups]),
  )
  next_slot = np.array([1 + len(s.vehicle_lane) for s in setups])
  return vehicles.concatenate(veh, traffic_rows), context, next_slot


def _initial_pedestrians(world: World, setups, slots: int):
  def stack(name, fill=0.0, dtype=np.float64):
    return _pad_stack(
        [getattr(s, name) for s in setups], slots, fill, dtype
    ).reshape((len(setups) * slots,) + getattr(setups[0], name).shape[1:])

  edge = stack("ped_edge", 0, np.int32)
  active = _pad_stack(
      [np.ones(len(s.ped_edge), bool) for s in setups], slots, False, bool
  ).ravel()
  size = stack("ped_size")
  m = len(edge)
  return peds_lib.Pedestrians(
      active=active,
      edge=edge,
      u=stack("ped_u"),
      direction=stack("ped_direction", 1.0),
      speed=stack("ped_speed"),
      lateral=stack("ped_lateral"),
      waiting=np.zeros(m, bool),
      next_edge=np.full(m, -1, np.int32),
      choices=np.zeros(m, np.int32),
      yaw=np.zeros(m),
      length=size[:, 0],
      width=size[:, 1],
      height=size[:, 2],
  )


def simulate(
    world: World,
    setups: list[population.SceneSetup],
    num_frames: int,
    warmup_frames: int = 50,
    log_radius_m: float | None = None,
) -> SimLog:
  """Simulates scenes from their setups; logs `num_frames` after the warm-up.

  log_radius_m: if given, a vehicle is logged only at frames where its lane
    comes within this distance of its scene's ego (its centre lies within a
    few metres of its lane); at others it is absent from the log. What a
    sensor of a shorter range reports does not change, and the poses of the
    many vehicles far away are not computed. None logs every vehicle.
  """
  city, network = world.city, world.network
  num_scenes = len(setups)
  veh, context, next_slot = _initial_vehicles(
      world, setups, warmup_frames + num_frames
  )
  ped_slots = max(1, max(len(s.ped_edge) for s in setups))
  peds = _initial_pedestrians(world, setups, ped_slots)
  turns = peds_lib.turn_draws(context.scene_key, ped_slots)
  style = expert.draw_styles(context.scene_key)
  expert.apply_style(veh, style)
  clock = np.array([s.clock_s for s in setups])
  ego = np.arange(num_scenes)  # the egos are the first rows, always
  recorder = _Recorder(
      num_frames,
      num_scenes,
      int(context.capacity.max()),
      ped_slots,
      len(city.light_junction),
      network,
      log_radius_m,
  )

  num_crosswalks = len(city.road_map.crosswalks)
  num_steps = warmup_frames + num_frames
  # Signals depend on the clock only: all steps at once.
  time_s = (clock[None] + np.arange(num_steps)[:, None] * vehicles.DT).ravel()
  all_colours = signals.light_colours(city, time_s).reshape(
      num_steps, num_scenes, -1
  )
  all_walk = signals.walk_allowed(city, time_s).reshape(
      num_steps, num_scenes, -1
  )
  for step in range(num_steps):
    colours, walk = all_colours[step], all_walk[step]
    veh.lateral[ego] = expert.lane_offset(style, step * vehicles.DT)
    lane_change.finish(context.lane_changes, veh)
    positions = leaders.LanePositions(veh, network.num_lanes)
    if lane_change.begin(veh, context, positions, step):
      positions = leaders.LanePositions(veh, network.num_lanes)
    offsets = leaders.route_offsets(veh, network)
    table = crosswalks.crossing_table(veh, network, offsets)
    committed = crosswalks.committed_crossings(
        veh, table, num_scenes, num_crosswalks
    )
    peds_lib.step_pedestrians(
        peds,
        world.ped_network,
        context.scene_key,
        ped_slots,
        walk,
        committed,
        vehicles.DT,
        turns,
    )
    hull = peds_lib.crossing_hull(
        peds, world.ped_network, num_scenes, num_crosswalks, ped_slots
    )
    frame = step - warmup_frames
    if frame >= 0:
      recorder.record(
          frame,
          veh,
          peds,
          world,
          colours,
          lane_change.lateral_offset(context.lane_changes, veh.s[:num_scenes]),
      )
    veh = traffic.step_vehicles(
        veh, context, colours, hull, step, positions, offsets, table
    )
    if frame >= 0:
      recorder.ego_reason[frame] = veh.reason[:num_scenes]
      recorder.ego_accel[frame] = veh.accel[:num_scenes]
    veh = arrivals.spawn_arrivals(veh, context, next_slot, step)
  return recorder.log(setups, peds)


def _scatter_pairs(table: np.ndarray, where: np.ndarray, pairs: np.ndarray):
  """table.reshape(-1, 2)[where] = pairs, for a table (..., 2) and pairs (n, 2)
  of its dtype.

  Each pair is moved as one opaque item of twice the element size: numpy's
  fancy assignment of 1-D items is ~5x faster than of rows, and the copy is bit
  for bit the same.
  """
  item = np.dtype((np.void, 2 * table.dtype.itemsize))
  flat = table.reshape(-1, 2)  # a view (the tables are contiguous)
  flat.view(item).reshape(-1)[where] = (
      np.ascontiguousarray(pairs, table.dtype).view(item).reshape(-1)
  )


class _Recorder:
  """What `simulate` logs frame by frame, assembled into a `SimLog` at the end.

  Vehicles are kept as compact per-frame rows until the end, when the number of
  vehicle slots any scene used is known (a scene reserves slots for arrivals
  that mostly never come): the log then has no columns that are never used, and
  is written in one pass instead of one scatter per frame.

  Per-frame arrays are frame-major, (F, S, ...), as the log stores them.
  """

  def __init__(
      self,
      num_frames: int,
      num_scenes: int,
      capacity: int,
      ped_slots: int,
      num_lights: int,
      network: net_lib.LaneNetwork,
      log_radius_m: float | None,
  ):
    self.num_scenes, self.capacity, self.ped_slots = (
        num_scenes,
        capacity,
        ped_slots,
    )
    self.log_radius_m = log_radius_m
    # Bounding boxes (NL, 2) of the lane centrelines, for `log_radius_m`.
    self.lane_low, self.lane_high = net_lib.lane_boxes(network)
    zeros = lambda *shape, dtype=np.float64: np.zeros(
        (num_frames, num_scenes) + shape, dtype
    )
    self.ego_xy, self.ego_yaw, self.ego_speed = zeros(2), zeros(), zeros()
    self.ego_accel, self.ego_reason = zeros(), zeros(dtype=np.int8)
    self.ego_lane = zeros(dtype=np.int32)
    self.light_colour = zeros(num_lights, dtype=np.int8)
    self.ped_xy = zeros(ped_slots, 2)
    self.ped_yaw = zeros(ped_slots, dtype=np.float32)
    self.ped_velocity = zeros(ped_slots, 2, dtype=np.float32)
    self.ped_present = zeros(ped_slots, dtype=bool)
    # Vehicle rows, frame after frame: (scene, slot) cell, xy, yaw, velocity
    # (each list starts with an empty block, so that none is ever empty).
    self.rows_per_frame = np.zeros(num_frames, np.int64)
    self.cells = [np.zeros(0, np.int64)]
    self.xy = [np.zeros((0, 2))]
    self.yaw = [np.zeros(0, np.float32)]
    self.velocity = [np.zeros((0, 2), np.float32)]
    # Kind and extent of every (scene, slot) logged at least once.
    self.slot_kind = np.zeros(num_scenes * capacity, np.int8)
    self.slot_extent = np.zeros((num_scenes * capacity, 3), np.float32)

  def record(
      self,
      frame: int,
      veh: vehicles.Vehicles,
      peds: peds_lib.Pedestrians,
      world: World,
      colours: np.ndarray,
      ego_shift,
  ) -> None:
    """Logs frame `frame`: vehicles, pedestrians and lights (S, NT) now;
    ego_shift: the egos' lane-change offsets and slopes (S,) (`vehicle_poses`).
    """
    num_scenes, ped_slots = self.num_scenes, self.ped_slots
    # The egos are the first rows.
    ego_xy, ego_yaw = vehicle_poses(
        veh, world.network, np.arange(num_scenes), ego_shift
    )
    self.ego_xy[frame] = ego_xy
    self.ego_yaw[frame] = ego_yaw
    self.ego_speed[frame] = veh.v[:num_scenes]
    self.ego_lane[frame] = veh.route[:num_scenes, 0]
    rows = self._logged_rows(veh, ego_xy)
    xy, yaw = vehicle_poses(veh, world.network, rows)
    cell = veh.scene.take(rows) * self.capacity + veh.slot.take(rows)
    speed = veh.v.take(rows)
    velocity = np.empty((len(yaw), 2), np.float32)
    velocity[:, 0] = np.cos(yaw) * speed
    velocity[:, 1] = np.sin(yaw) * speed
    self.rows_per_frame[frame] = len(cell)
    self.cells.append(cell)
    self.xy.append(xy)
    self.yaw.append(yaw.astype(np.float32))
    self.velocity.append(velocity)
    # Arrivals fill new slots during the scene (slots are never reused).
    self.slot_kind[cell] = veh.kind.take(rows)
    self.slot_extent[cell, 0] = veh.length.take(rows)
    self.slot_extent[cell, 1] = veh.width.take(rows)
    self.slot_extent[cell, 2] = veh.height.take(rows)
    ped_xy, ped_yaw = peds_lib.pedestrian_poses(peds, world.ped_network)
    walking = ~peds.waiting & (peds.speed > 0)
    ped_speed = peds.speed * walking
    per_scene = lambda values: values.reshape(num_scenes, ped_slots)
    self.ped_xy[frame] = ped_xy.reshape(num_scenes, ped_slots, 2)
    self.ped_yaw[frame] = per_scene(ped_yaw)
    self.ped_velocity[frame, ..., 0] = per_scene(np.cos(ped_yaw) * ped_speed)
    self.ped_velocity[frame, ..., 1] = per_scene(np.sin(ped_yaw) * ped_speed)
    self.ped_present[frame] = per_scene(peds.active)
    self.light_colour[frame] = colours

  def _logged_rows(
      self, veh: vehicles.Vehicles, ego_xy: np.ndarray
  ) -> np.ndarray:
    """Rows (n,) of the vehicles to log (not the egos): all, or those whose
    lane's box comes within `log_radius_m` of their ego at (S, 2)."""
    if self.log_radius_m is None:
      return np.arange(self.num_scenes, len(veh))
    lane = veh.route[self.num_scenes :, 0]
    ego = ego_xy.take(veh.scene[self.num_scenes :], axis=0)
    outside = np.maximum(
        np.maximum(
            self.lane_low.take(lane, axis=0) - ego,
            ego - self.lane_high.take(lane, axis=0),
        ),
        0.0,
    )
    near = outside[:, 0] ** 2 + outside[:, 1] ** 2 < self.log_radius_m**2
    return self.num_scenes + near.nonzero()[0]

  def log(
      self, setups: list[population.SceneSetup], peds: peds_lib.Pedestrians
  ) -> SimLog:
    """The `SimLog` of the recorded frames (peds: for their body sizes)."""
    num_frames, num_scenes = self.ego_yaw.shape
    capacity, ped_slots = self.capacity, self.ped_slots
    cells = np.concatenate(self.cells)
    slot = cells % capacity
    vehicle_objects = max(1, int(slot.max(initial=0)))  # slots 1.. of scenes
    num_parked = max(1, max(len(s.parked_yaw) for s in setups))
    num_clutter = max(1, max(len(s.clutter_yaw) for s in setups))
    num_objects = vehicle_objects + ped_slots + num_parked + num_clutter
    zeros = lambda *shape, dtype=np.float64: np.zeros(
        (num_frames, num_scenes, num_objects) + shape, dtype
    )
    object_xy, object_velocity = zeros(2), zeros(2, dtype=np.float32)
    object_yaw, present = zeros(dtype=np.float32), zeros(dtype=bool)
    kind = np.zeros((num_scenes, num_objects), np.int8)
    extent = np.zeros((num_scenes, num_objects, 3), np.float32)

    frame = np.repeat(np.arange(num_frames), self.rows_per_frame)
    where = (frame * num_scenes + cells // capacity) * num_objects + slot - 1
    _scatter_pairs(object_xy, where, np.concatenate(self.xy))
    object_yaw.reshape(-1)[where] = np.concatenate(self.yaw)
    _scatter_pairs(object_velocity, where, np.concatenate(self.velocity))
    present.reshape(-1)[where] = True
    slots = slice(1, vehicle_objects + 1)
    kind[:, :vehicle_objects] = self.slot_kind.reshape(num_scenes, -1)[:, slots]
    extent[:, :vehicle_objects] = self.slot_extent.reshape(num_scenes, -1, 3)[
        :, slots
    ]

    peds_at = slice(vehicle_objects, vehicle_objects + ped_slots)
    object_xy[:, :, peds_at] = self.ped_xy
    object_yaw[:, :, peds_at] = self.ped_yaw
    object_velocity[:, :, peds_at] = self.ped_velocity
    present[:, :, peds_at] = self.ped_present
    kind[:, peds_at] = agent_types.PEDESTRIAN
    extent[:, peds_at] = np.stack(
        [peds.length, peds.width, peds.height], -1
    ).reshape(num_scenes, ped_slots, 3)
    first_parked = vehicle_objects + ped_slots
    for first, fields, static_kind in (
        (
            first_parked,
            ("parked_xy", "parked_yaw", "parked_size"),
            agent_types.PARKED_CAR,
        ),
        (
            first_parked + num_parked,
            ("clutter_xy", "clutter_yaw", "clutter_size"),
            agent_types.CLUTTER,
        ),
    ):
      for s, setup in enumerate(setups):
        xy, yaw, size = (getattr(setup, name) for name in fields)
        at = slice(first, first + len(yaw))
        object_xy[:, s, at] = xy
        object_yaw[:, s, at] = yaw
        present[:, s, at] = True
        kind[s, at] = static_kind
        extent[s, at] = size

    by_scene = lambda array: np.moveaxis(array, 0, 1)  # (S, F, ...) views
    return SimLog(
        ego_xy=by_scene(self.ego_xy),
        ego_yaw=by_scene(self.ego_yaw),
        ego_speed=by_scene(self.ego_speed),
        ego_accel=by_scene(self.ego_accel),
        ego_reason=by_scene(self.ego_reason),
        ego_lane=by_scene(self.ego_lane),
        object_xy=by_scene(object_xy),
        object_yaw=by_scene(object_yaw),
        object_velocity=by_scene(object_velocity),
        object_present=by_scene(present),
        object_kind=kind,
        object_extent=extent,
        object_key=np.broadcast_to(
            np.concatenate(
                [
                    1 + np.arange(vehicle_objects),
                    OBJECT_GROUP + np.arange(ped_slots),
                    2 * OBJECT_GROUP + np.arange(num_parked),
                    3 * OBJECT_GROUP + np.arange(num_clutter),
                ]
            ),
            (num_scenes, num_objects),
        ).copy(),
        light_colour=by_scene(self.light_colour),
    )


AXLE_FRACTION = 0.3  # axles sit this fraction of the length from the centre


def _path_point(
    veh: vehicles.Vehicles,
    network: net_lib.LaneNetwork,
    along: np.ndarray,
    lateral: np.ndarray,
    rows: np.ndarray,
):
  """World points (..., n, 2) `along` (..., n) metres from the centres of
  vehicles `rows` (n,) along their paths, `lateral` (n,) left of them.

  Beyond the current lane's end the next route lane is used; before its start,
  the lane the vehicle came from (or the current lane's first point).
  """
  route = veh.route.take(rows, axis=0)
  prev_lane = veh.prev_lane.take(rows)
  lane, s = route[:, 0], veh.s.take(rows) + along
  length = network.length.take(lane)
  ahead = s > length
  behind = (s < 0.0) & (prev_lane >= 0)
  prev = np.maximum(prev_lane, 0)
  use_lane = np.where(ahead, route[:, 1], np.where(behind, prev, lane))
  use_s = np.where(
      ahead,
      s - length,
      np.where(behind, network.length.take(prev) + s, np.maximum(s, 0.0)),
  )
  return net_lib.lane_pose(network, use_lane, use_s, lateral)


def vehicle_poses(
    veh: vehicles.Vehicles,
    network: net_lib.LaneNetwork,
    rows: np.ndarray | None = None,
    shift=None,
):
  """World centre xy (n, 2) and body yaw (n,) of vehicles `rows` (n,) (all
  N if None).

  The body lies along the chord between its axles, which both follow the lane
  path (so on a bend the body cuts slightly inside, as real vehicles do, rather
  than sticking out tangentially). Lateral offsets are clipped to the lane.
  shift: None, or (offset, slope) (n,) of a lane change: a further offset
  left of the lane [m] (not clipped) that changes by `slope` per metre along
  it (so the axles sit at different offsets and the body turns).
  """
  if rows is None:
    rows = np.arange(len(veh))
  lane = veh.route.take(rows, axis=0)[:, 0]
  width = veh.width.take(rows)
  room = np.maximum(0.5 * (network.width.take(lane) - width) - 0.15, 0.0)
  lateral = np.minimum(np.maximum(veh.lateral.take(rows), -room), room)
  axle = AXLE_FRACTION * veh.length.take(rows)
  if shift is not None:
    offset, slope = shift
    lateral = np.stack(
        [lateral + offset + slope * axle, lateral + offset - slope * axle]
    )
  (front, rear), _ = _path_point(
      veh, network, np.stack([axle, -axle]), lateral, rows
  )
  chord = front - rear
  return 0.5 * (front + rear), np.arctan2(chord[:, 1], chord[:, 0])
