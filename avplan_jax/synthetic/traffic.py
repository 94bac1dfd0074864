"""Vehicle traffic: lane following, junction rights of way, lights, crosswalks.

Every vehicle (cars, vans, trucks, buses, cyclists and the ego) lives in lane
coordinates: a short route of upcoming lanes (`route[:, 0]` is the current one),
the arc length `s` of its centre along the current lane, and a lateral offset. The
longitudinal model is the Intelligent Driver Model (IDM) against the most
restrictive of: the vehicle ahead along the route (including the first vehicles on
the next lanes and on sibling connectors that still overlap), a stop line it may
not pass, and a crosswalk with a pedestrian who has not yet crossed its lane.

Junctions are collision-free by construction: a vehicle may pass the stop line at
the end of its lane only with a *grant* for the connector it takes, and a grant is
given only when (a) its light allows it (green, or yellow too late to stop), (b)
it has halted at a stop sign if it has one, (c) no conflicting connector is
occupied or granted, (d) no vehicle of higher priority approaches a connector it
must yield to within its accepted gap, (e) the exit lane has room, and (f) no
conflicting request precedes it (higher rank, or equal rank and asked earlier),
whether that request can be granted yet or not. An ungranted
vehicle is held at its stop line. Red revokes a grant not yet used.

Vehicles of a batch of scenes live in flat arrays of the vehicles present (N),
each with its scene and slot (its identity within the scene; slot 0 is the ego,
and the first S rows are the egos of scenes 0..S-1). Arrivals are appended and
departures removed, so the arrays never hold empty slots.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.synthetic import agent_types
from avplan_jax.synthetic import city_map as cm
from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic import network as net_lib

DT = 0.1  # [s]
ROUTE = 4  # lanes known ahead, the current one included
LOOKAHEAD_M = 150.0
_KEY_SPAN = 1024.0  # > any lane length: (scene, lane, s) -> one sortable float
MAX_DECELERATION = 8.0  # physical braking limit [m/s^2]
YELLOW_DECELERATION = 3.0  # stop on yellow if it needs less than this [m/s^2]
STOP_SIGN_SPEED = 0.3  # [m/s] counts as halted
STOP_MARGIN_M = 1.0  # front bumper stops this far before a stop line / crosswalk

# Why a vehicle's acceleration is what it is (the binding constraint).
FREE, LEADER, LIGHT, JUNCTION, STOP_SIGN, PEDESTRIAN = range(6)
REASONS = ("free", "leader", "light", "junction", "stop_sign", "pedestrian")

_STREAM_CHOICE = 11
_STREAM_PARAMS = 12


@dataclasses.dataclass
class Vehicles:
  """The N vehicles present in a batch of scenes (see the module docstring).

  Attributes:
    scene: (N,) int scene of the vehicle; slot: (N,) int its slot in the scene.
    kind: (N,) int8 `agent_types` kind.
    route: (N, ROUTE) int32 current and upcoming lanes.
    s: (N,) centre arc length along route[:, 0] [m].
    v: (N,) speed [m/s]; accel: (N,) last applied acceleration [m/s^2].
    length, width, height: (N,) [m].
    lateral: (N,) preferred offset left of the lane centre [m].
    speed_factor: (N,) desired speed / speed limit.
    speed_cap: (N,) desired speed whatever the limit (cyclists), inf if none.
    headway: (N,) IDM time headway [s]; min_gap: (N,) IDM jam gap [m].
    max_accel, comfort_decel: (N,) IDM a and b [m/s^2].
    gap_acceptance: (N,) gap to higher-priority traffic accepted [s].
    response_time: (N,) lag of the applied acceleration [s] (0: none).
    prev_lane: (N,) int32 lane left last (its connector may still hold the tail).
    granted: (N,) int32 connector the vehicle may enter, -1 if none.
    halted: (N,) bool has stopped at its stop sign.
    wait_since: (N,) int32 step its current junction request began, -1 if none.
    choices: (N,) int32 route choices made (keys the random choice).
    reason: (N,) int8 binding constraint of the last step.
  """

  scene: np.ndarray
  slot: np.ndarray
  kind: np.ndarray
  route: np.ndarray
  s: np.ndarray
  v: np.ndarray
  accel: np.ndarray
  length: np.ndarray
  width: np.ndarray
  height: np.ndarray
  lateral: np.ndarray
  speed_factor: np.ndarray
  speed_cap: np.ndarray
  headway: np.ndarray
  min_gap: np.ndarray
  max_accel: np.ndarray
  comfort_decel: np.ndarray
  gap_acceptance: np.ndarray
  response_time: np.ndarray
  prev_lane: np.ndarray
  granted: np.ndarray
  halted: np.ndarray
  wait_since: np.ndarray
  choices: np.ndarray
  reason: np.ndarray

  def __len__(self) -> int:
    return len(self.s)


_VEHICLE_FIELDS = tuple(f.name for f in dataclasses.fields(Vehicles))


def select(veh: Vehicles, keep: np.ndarray) -> Vehicles:
  """The vehicles where keep (N,) bool is true, in order."""
  rows = keep.nonzero()[0]  # one mask scan for all fields
  return Vehicles(**{name: getattr(veh, name).take(rows, axis=0)
                     for name in _VEHICLE_FIELDS})


def concatenate(first: Vehicles, second: Vehicles) -> Vehicles:
  return Vehicles(**{name: np.concatenate([getattr(first, name),
                                           getattr(second, name)])
                     for name in _VEHICLE_FIELDS})


_PLANNED_CHOICES = ROUTE - 1  # choices -1 .. -(ROUTE - 1) plan a new route
_TABLED_CHOICES = 32  # route choices per slot drawn ahead; later ones hashed


@dataclasses.dataclass
class SlotDraws:
  """The random draws of every vehicle slot of a batch, made at once.

  Hashing the few vehicles that arrive or change lanes at a step costs far more
  per value (numpy call overhead) than one pass over all slots. The values are
  `counter_random`'s for the same keys, so none depends on when it is drawn.

  Attributes:
    params: (S, C, 10) uniforms of the sizes and habits (`new_vehicles`).
    lateral: (S, C) standard normal preferred lane offset.
    kind: (S, C) uniform picking the kind (`draw_kind`).
    choice: (S, C, _PLANNED_CHOICES + _TABLED_CHOICES) uniforms of route
      choices -_PLANNED_CHOICES .. _TABLED_CHOICES - 1 (`choose_successors`).
  """

  params: np.ndarray
  lateral: np.ndarray
  kind: np.ndarray
  choice: np.ndarray

  def cells(self, scene: np.ndarray, slot: np.ndarray) -> np.ndarray:
    """Flat (scene, slot) indices into the (S, C) tables."""
    return np.asarray(scene) * self.kind.shape[1] + np.asarray(slot)


def slot_draws(scene_key: np.ndarray, num_slots: int) -> SlotDraws:
  """`SlotDraws` of slots 0 .. num_slots - 1 of scenes with keys (S,)."""
  key = scene_key[:, None, None]
  slot = np.arange(num_slots)[None, :, None]
  choices = np.arange(-_PLANNED_CHOICES, _TABLED_CHOICES)
  return SlotDraws(
      params=counter_random.uniform(key, slot, _STREAM_PARAMS, np.arange(10)),
      lateral=counter_random.normal(key[..., 0], slot[..., 0], 13),
      kind=counter_random.uniform(key[..., 0], slot[..., 0], _STREAM_PARAMS, 99),
      choice=counter_random.uniform(key, slot, choices, _STREAM_CHOICE))


@dataclasses.dataclass
class TrafficContext:
  """What stays fixed while a batch of S scenes is simulated.

  Attributes:
    network: the lanes.
    scene_key: (S,) int64 random key of each scene.
    region: (S, NL) bool lanes simulated in each scene (leaving them despawns).
    entry_scene, entry_lane: (E,) int32 where vehicles arrive from outside.
    arrival_rate: (S,) arrivals per entry lane per second.
    arrivals: per step, the entries (indices into entry_*) where a vehicle
      arrives (Bernoulli per step, keyed by scene, lane and step).
    capacity: (S,) vehicle slots a scene may use (arrivals stop beyond).
    ego_route: (S, R) int32 the ego's planned lanes; ego_route_next: (S,)
      index of the next one to append to its route.
    draws: the random draws of every vehicle slot (`slot_draws`).
    lane_changes: the egos' lane changes under way (`lane_change.LaneChanges`),
      None if the egos never change lanes.
  """

  network: net_lib.LaneNetwork
  scene_key: np.ndarray
  region: np.ndarray
  entry_scene: np.ndarray
  entry_lane: np.ndarray
  arrival_rate: np.ndarray
  arrivals: list
  capacity: np.ndarray
  ego_route: np.ndarray
  ego_route_next: np.ndarray
  draws: SlotDraws
  lane_changes: object = None

  @property
  def num_scenes(self) -> int:
    return len(self.scene_key)


def _nonzero(mask: np.ndarray) -> np.ndarray:
  """Flat indices where the bool array `mask` is true: np.flatnonzero without
  its Python-level overhead (which counts on the many small masks of a step)."""
  return mask.ravel().nonzero()[0]


# ------------------------------------------------------------ vehicle creation


def arrival_steps(scene_key: np.ndarray, entry_scene: np.ndarray,
                  entry_lane: np.ndarray, arrival_rate: np.ndarray,
                  num_steps: int) -> list[np.ndarray]:
  """For each step, the entries (E,) where a vehicle arrives at that step."""
  steps = np.arange(num_steps)[:, None]
  u = counter_random.uniform(scene_key[entry_scene][None], entry_lane[None],
                             steps, 21)
  hits = u < arrival_rate[entry_scene][None] * DT
  return [_nonzero(row) for row in hits]


def new_vehicles(context: TrafficContext, scene: np.ndarray, slot: np.ndarray,
                 route: np.ndarray, s: np.ndarray, v: np.ndarray,
                 kind: np.ndarray) -> Vehicles:
  """n new vehicles in (scene, slot) (n,), drawing their sizes and habits.

  Everything drawn depends only on (scene, slot), never on the batch.
  Args: route (n, ROUTE), s, v, kind (n,).
  """
  n = len(slot)
  cells = context.draws.cells(scene, slot)
  draws = context.draws.params.reshape(-1, 10).take(cells, axis=0)
  u = lambda stream: draws[:, stream]
  low, high = agent_types.SIZE_LOW[kind], agent_types.SIZE_HIGH[kind]
  size = low + (high - low) * np.stack([u(0), u(1), u(2)], -1)
  cyclist = kind == agent_types.CYCLIST
  return Vehicles(
      scene=np.asarray(scene, np.int64), slot=np.asarray(slot, np.int64),
      kind=np.asarray(kind, np.int8), route=np.asarray(route, np.int32),
      s=np.asarray(s, np.float64), v=np.asarray(v, np.float64),
      accel=np.zeros(n), length=size[:, 0], width=size[:, 1],
      height=size[:, 2],
      # Cyclists keep to the right edge of their lane (clipped to it when used).
      lateral=np.where(cyclist, -10.0,
                       0.12 * context.draws.lateral.reshape(-1).take(cells)),
      speed_factor=0.85 + 0.3 * u(3),
      # Cyclists ride at 4-6.5 m/s whatever the limit.
      speed_cap=np.where(cyclist, 4.0 + 2.5 * u(9), np.inf),
      headway=1.0 + 0.8 * u(4), min_gap=1.8 + 1.2 * u(5),
      max_accel=np.where(cyclist, 0.8, 1.0 + 1.0 * u(6)),
      comfort_decel=1.6 + 1.2 * u(7), gap_acceptance=3.5 + 2.0 * u(8),
      response_time=np.zeros(n), prev_lane=np.full(n, -1, np.int32),
      granted=np.full(n, -1, np.int32), halted=np.zeros(n, bool),
      wait_since=np.full(n, -1, np.int32), choices=np.zeros(n, np.int32),
      reason=np.zeros(n, np.int8))


def desired_speed(veh: Vehicles, limit: np.ndarray) -> np.ndarray:
  """(N,) desired speed on lanes with speed limit (N,) [m/s]."""
  return np.minimum(veh.speed_factor * limit, veh.speed_cap)


def choose_successors(context: TrafficContext, scene: np.ndarray,
                      slot: np.ndarray, lane: np.ndarray,
                      choices: np.ndarray) -> np.ndarray:
  """Random successor of `lane` (n,) for vehicles (scene, slot), by movement."""
  network = context.network
  table = context.draws.choice
  width = table.shape[2]
  column = np.asarray(choices) + _PLANNED_CHOICES
  tabled = (column >= 0) & (column < width)
  u = table.reshape(-1).take(context.draws.cells(scene, slot) * width
                             + np.minimum(np.maximum(column, 0), width - 1))
  if not tabled.all():  # a vehicle that changed lanes unusually often
    late = ~tabled
    u[late] = counter_random.uniform(context.scene_key[scene[late]], slot[late],
                                     choices[late], _STREAM_CHOICE)
  # The pick: how many cumulative weights u reaches (column by column: numpy is
  # slow along a short axis).
  cum = network.successor_cum_weight.take(lane, axis=0)
  pick = np.zeros(len(u), np.int64)
  for k in range(cum.shape[1]):
    pick += u >= cum[:, k]
  pick = np.minimum(pick, network.successors.shape[1] - 1)
  return network.successors.reshape(-1).take(
      np.asarray(lane) * network.successors.shape[1] + pick)


# --------------------------------------------------------------- perception of


class LanePositions:
  """Active vehicles sorted by (scene, lane, s) for "first vehicle ahead" queries.

  Vehicle arc lengths are never negative (vehicles start at s > 0 and only move
  forward), which `first_on_lane` relies on.
  """

  def __init__(self, veh: Vehicles, num_lanes: int):
    self.num_lanes = num_lanes
    group = veh.scene * num_lanes + veh.route[:, 0]
    key = group * _KEY_SPAN + veh.s
    # Distinct keys have one order, which numpy's (SIMD) quicksort finds faster
    # than a stable sort; equal keys (vehicles at the very same spot) keep
    # their row order, as the stable sort gives it.
    self.order = np.argsort(key)
    self.key = key.take(self.order)
    self._ties = self.key[1:] == self.key[:-1]
    if self._ties.any():
      self.order = np.argsort(key, kind="stable")
      self.key = key.take(self.order)
    self._group = group
    self._head = None

  def first_after(self, scene, lane, s_from) -> np.ndarray:
    """Index of the first vehicle on `lane` with s > s_from, -1 if none. (n,)"""
    base = (scene * self.num_lanes + np.maximum(lane, 0)) * _KEY_SPAN
    pos = np.searchsorted(self.key, base + s_from, side="right")
    if len(self.key) == 0:
      return np.full(np.shape(lane), -1)
    pos_c = np.minimum(pos, len(self.key) - 1)
    hit = (pos < len(self.key)) & (self.key.take(pos_c) < base + _KEY_SPAN) & (
        lane >= 0)
    return np.where(hit, self.order.take(pos_c), -1)

  def last_before(self, scene, lane, s_to) -> np.ndarray:
    """Index of the last vehicle on `lane` with s < s_to, -1 if none. (n,)"""
    base = (scene * self.num_lanes + np.maximum(lane, 0)) * _KEY_SPAN
    if len(self.key) == 0:
      return np.full(np.shape(lane), -1)
    pos = np.searchsorted(self.key, base + s_to, side="left") - 1
    pos_c = np.maximum(pos, 0)
    hit = (pos >= 0) & (self.key.take(pos_c) >= base) & (lane >= 0)
    return np.where(hit, self.order.take(pos_c), -1)

  def first_on_lane(self, scene, lane) -> np.ndarray:
    """Index of the first vehicle on `lane` (n,) of `scene` (n,), -1 if none.

    The same as `first_after(scene, lane, -1.0)` (no vehicle has s <= -1), from
    a table of lane heads instead of a binary search per query.
    """
    if self._head is None:
      group = self._group.take(self.order)
      is_head = np.ones(len(group), bool)
      is_head[1:] = group[1:] != group[:-1]
      size = (int(group.max(initial=0)) // self.num_lanes + 1) * self.num_lanes
      self._head = np.full(size, -1, np.int64)
      self._head[group[is_head]] = self.order[is_head]
    found = self._head.take(np.asarray(scene) * self.num_lanes
                            + np.maximum(lane, 0))
    return np.where(lane >= 0, found, -1)

  def next_on_own_lane(self) -> np.ndarray:
    """(N,) for each vehicle the first one ahead of it on its lane, -1 if none.

    The same as `first_after(scene, route[:, 0], s)` for all vehicles at once:
    in the sorted order that is the end of the vehicle's run of equal keys.
    """
    n = len(self.key)
    rank = np.empty(n, np.int64)
    rank[self.order] = np.arange(n)
    pos = rank + 1
    if self._ties.any():  # vehicles at the very same spot: skip the run
      new_run = np.concatenate([[True], ~self._ties])
      run_ends = np.append(_nonzero(new_run)[1:], n)
      pos = run_ends.take(np.cumsum(new_run).take(rank) - 1)
    pos_c = np.minimum(pos, n - 1)
    hit = (pos < n) & (self.key.take(pos_c) < self._group * _KEY_SPAN
                       + _KEY_SPAN)
    return np.where(hit, self.order.take(pos_c), -1)


def route_offsets(veh: Vehicles, network: net_lib.LaneNetwork) -> np.ndarray:
  """(N, ROUTE) path distance from the vehicle centre to each route lane's start."""
  lengths = network.length.take(veh.route)
  # Running sums column by column (numpy is slow along a short last axis).
  offsets = np.empty(lengths.shape)
  offsets[:, 0] = 0.0
  start = offsets[:, 0]
  for k in range(1, ROUTE):
    offsets[:, k] = start = start + lengths[:, k - 1]
  return offsets - veh.s[:, None]


def find_leaders(veh: Vehicles, context: TrafficContext, positions: LanePositions,
                 offsets: np.ndarray):
  """Nearest vehicle ahead along each route: (gap [m], its speed, its index).

  Gaps are bumper to bumper along the path; inf / -1 where none within reach.
  Vehicles on a sibling connector (same lane of origin) count until their rear
  has cleared the stretch where the two paths overlap.
  """
  network = context.network
  n = len(veh.s)
  scene = veh.scene
  half = 0.5 * veh.length
  rear = veh.s - half  # of each vehicle as a candidate leader

  def consider(rows, candidate, path_offset, extra_ok=None):
    """Keeps the candidates (-1 none) of vehicles `rows` that are nearer."""
    ok = candidate >= 0
    if extra_ok is not None:
      ok &= extra_ok
    c = np.maximum(candidate, 0)
    g = path_offset + veh.s.take(c) - half.take(c) - half.take(rows)
    better = ok & (g < gap.take(rows))
    gap[rows[better]] = g[better]
    leader[rows[better]] = candidate[better]

  candidate = positions.next_on_own_lane()
  c = np.maximum(candidate, 0)
  gap = np.where(candidate >= 0, -veh.s + veh.s.take(c) - half.take(c) - half,
                 np.inf)
  leader = np.where(candidate >= 0, candidate, -1)
  # Without a leader on its own lane, the leader is the first vehicle on the
  # nearest next lane that has one (within reach): the later lanes are farther.
  rows = _nonzero(np.isinf(gap) & (offsets[:, 1] < LOOKAHEAD_M))
  if len(rows):
    heads = positions.first_on_lane(scene.take(rows)[:, None],
                                    veh.route[rows, 1:])
    reach = offsets[rows, 1:]
    candidate = np.full(len(rows), -1)
    path_offset = np.zeros(len(rows))
    for k in range(ROUTE - 2, -1, -1):  # the nearest lane is written last
      found = (heads[:, k] >= 0) & (reach[:, k] < LOOKAHEAD_M)
      candidate = np.where(found, heads[:, k], candidate)
      path_offset = np.where(found, reach[:, k], path_offset)
    consider(rows, candidate, path_offset)
  lane_kind = network.kind.take(veh.route[:, :2])
  for k_route in (0, 1):
    rows = _nonzero((lane_kind[:, k_route] == cm.CONNECTOR)
                    & (offsets[:, k_route] < 30.0))
    if len(rows) == 0:
      continue
    lane = veh.route[rows, k_route]
    siblings = network.siblings.take(lane, axis=0)  # (r, MAX_SIBLINGS)
    row_scene = scene.take(rows)[:, None]
    if k_route == 0:
      candidates = positions.first_after(row_scene, siblings,
                                         veh.s.take(rows)[:, None])
    else:
      candidates = positions.first_on_lane(row_scene, siblings)
    overlapping = (rear.take(np.maximum(candidates, 0))
                   < network.sibling_clear_s.take(lane, axis=0))
    path_offset = offsets[rows, k_route]
    for k_sib in range(siblings.shape[1]):
      consider(rows, candidates[:, k_sib], path_offset, overlapping[:, k_sib])
  if context.lane_changes is not None:
    _keep_clear_of_the_lane_left(veh, context.lane_changes.origin, positions,
                                 consider)
  speed = np.where(leader >= 0, veh.v.take(np.maximum(leader, 0)), 0.0)
  return gap, speed, leader


def _keep_clear_of_the_lane_left(veh: Vehicles, origin: np.ndarray,
                                 positions: LanePositions, consider) -> None:
  """While an ego changes lanes (its route is already on the new lane) it is
  on both: it also keeps behind the vehicle ahead on the lane it leaves, and
  the vehicle behind it there keeps behind it.

  origin: (S,) the lane each scene's ego (row = scene) is leaving, -1 if none.
  consider: `find_leaders`' update of (gap, leader) for rows and candidates.
  """
  egos = _nonzero(origin >= 0)
  if len(egos) == 0:
    return
  lane, s = origin.take(egos), veh.s.take(egos)
  ahead = positions.first_after(egos, lane, s)
  consider(egos, ahead, -s)
  behind = positions.last_before(egos, lane, s)
  has = behind >= 0
  followers = behind[has]
  consider(followers, egos[has], -veh.s.take(followers))


# ------------------------------------------------------------------- junctions


def is_long(kind: np.ndarray) -> np.ndarray:
  """(...) bool kinds whose swept path needs the `conflict_long` rules."""
  return (kind == agent_types.TRUCK) | (kind == agent_types.BUS)


def _occupancy(veh: Vehicles, context: TrafficContext):
  """(S * NL,) bool flat (scene, lane) connectors holding a vehicle, its tail, or
  a grant; and the same for long vehicles only."""
  network = context.network
  num_lanes = network.num_lanes
  occupied = np.zeros(context.num_scenes * num_lanes, bool)
  occupied_long = np.zeros_like(occupied)
  row = veh.scene * num_lanes
  lane = veh.route[:, 0]
  prev = np.maximum(veh.prev_lane, 0)
  on = network.kind.take(lane) == cm.CONNECTOR
  tail = ((veh.prev_lane >= 0) & (veh.s < 0.5 * veh.length)
          & (network.kind.take(prev) == cm.CONNECTOR))
  held = veh.granted >= 0
  long = is_long(veh.kind)
  for where, lanes in ((on, lane), (tail, prev), (held, veh.granted)):
    cells = (row + lanes)[where]
    occupied[cells] = True
    occupied_long[cells[long[where]]] = True
  return occupied, occupied_long


def junction_control(veh: Vehicles, context: TrafficContext, colours: np.ndarray,
                     positions: LanePositions, leader_gap: np.ndarray,
                     step: int):
  """Updates grants and stop-sign halts; returns the stop-line constraint.

  Args:
    veh: the vehicles (grants, halts and request times are updated in place).
    context: batch constants.
    colours: (S, NT) light colours now.
    positions: `LanePositions` of the vehicles.
    leader_gap: (N,) gap to the vehicle ahead (only the first vehicle of a queue,
      whose leader has passed the line, asks for a grant).
    step: simulation step (orders simultaneous requests first-come first-served).

  Returns:
    stop_gap: (N,) front bumper to the point the vehicle must stop at, inf if
      free to go; reason: (N,) int8 LIGHT / JUNCTION / STOP_SIGN of that stop;
      hold: (N,) path metres the vehicle may not move beyond this step.
  """
  network = context.network
  num_lanes = network.num_lanes
  n = len(veh.s)
  scene = veh.scene
  lane, nxt = veh.route[:, 0], veh.route[:, 1]
  front_to_line = network.length.take(lane) - veh.s - 0.5 * veh.length
  # Vehicles whose front is past the line are in the junction (with a grant).
  approaching = (network.kind.take(lane) == cm.SEGMENT) & (front_to_line > 0.0)
  v = veh.v
  light = network.light.take(lane)
  has_light = light >= 0
  colour = np.where(has_light, colours.reshape(-1).take(
      scene * colours.shape[1] + np.maximum(light, 0)), cm.GREEN)
  can_stop = front_to_line > v * v / (2.0 * YELLOW_DECELERATION)
  # A left turner waiting at the line for oncoming traffic turns on yellow, once
  # the oncoming vehicles stop (as it would from inside the junction in reality).
  waiting_left = ((network.movement.take(nxt) == cm.LEFT) & (v < 0.5)
                  & (front_to_line < 3.0))
  light_stops = approaching & has_light & (
      (colour == cm.RED) | ((colour == cm.YELLOW) & can_stop & ~waiting_left))

  # A grant not yet used is withdrawn when the light says stop.
  revoke = light_stops & (veh.granted == nxt)
  veh.granted[revoke] = -1

  stop_sign = approaching & network.stop_sign.take(lane)
  halt_now = stop_sign & (v < STOP_SIGN_SPEED) & (front_to_line < 3.0)
  veh.halted |= halt_now
  request_distance = v * v / (2.0 * veh.comfort_decel) + 1.5 * v + 6.0
  waiting = approaching & (veh.granted != nxt)
  first_in_queue = leader_gap > front_to_line
  in_window = waiting & (front_to_line < request_distance) & first_in_queue
  new_request = in_window & (veh.wait_since < 0)
  veh.wait_since[new_request] = step
  allowed = in_window & ~light_stops & (~stop_sign | veh.halted)

  pending = _nonzero(allowed)
  if len(pending):
    occupied, occupied_long = _occupancy(veh, context)
    eta = np.full(occupied.shape, np.inf)
    intending = approaching & ~light_stops & ~stop_sign & (front_to_line < 80.0)
    idx = _nonzero(intending)
    np.minimum.at(eta, scene.take(idx) * num_lanes + nxt.take(idx),
                  np.maximum(front_to_line.take(idx), 0.0)
                  / np.maximum(v.take(idx), 1.0))
    p_lane, p_scene = nxt.take(pending), scene.take(pending)
    p_row = (p_scene * num_lanes)[:, None]
    p_long = is_long(veh.kind.take(pending))

    def any_listed(lists, table, test=None):
      """Any entry of the flat (scene, lane) table at the listed lanes (m, K).

      test(values) picks the entries that count (all true ones if None); with
      table None, test(cells) does the lookup itself.
      """
      cells = p_row + np.maximum(lists, 0)
      if table is None:
        hit = test(cells)
      else:
        values = table.take(cells)
        hit = values if test is None else test(values)
      return (hit & (lists >= 0)).any(axis=1)

    normal_list = network.conflict_list.take(p_lane, axis=0)
    long_list = network.conflict_long_list.take(p_lane, axis=0)
    # The long-vehicle conflicts hold against long vehicles, or against anyone
    # when the asking vehicle is long itself (the long tables are subsets of
    # the others, so one lookup per lane does).
    long_rows = p_long[:, None]
    blocked = any_listed(normal_list, occupied)
    blocked |= any_listed(long_list, None, lambda cells: np.where(
        long_rows, occupied.take(cells), occupied_long.take(cells)))
    accepted = veh.gap_acceptance.take(pending)[:, None]
    blocked |= any_listed(network.yields_list.take(p_lane, axis=0), eta,
                          lambda values: values < accepted)
    exit_lane = veh.route[pending, 2]
    first = positions.first_on_lane(p_scene, exit_lane)
    f = np.maximum(first, 0)
    room = (first < 0) | (veh.s.take(f) - 0.5 * veh.length.take(f)
                          > veh.length.take(pending) + 2.0)
    room |= (first >= 0) & (veh.v.take(f) > 2.0)
    # Every allowed request, blocked or not, holds its place in the order: a
    # vehicle of higher rank, or of equal rank that asked earlier, goes first, so
    # a stream of followers cannot starve a waiting crossing vehicle.
    order = np.lexsort((pending, veh.wait_since.take(pending),
                        -network.priority_rank.take(p_lane)))
    place = np.empty(len(pending), np.int64)
    place[order] = np.arange(len(pending))
    best = np.full(occupied.shape, len(pending))  # best place asking per lane
    best_long = best.copy()
    cells = p_scene * num_lanes + p_lane
    np.minimum.at(best, cells, place)
    np.minimum.at(best_long, cells[p_long], place[p_long])
    ahead = lambda values: values < place[:, None]
    preceded = any_listed(normal_list, best, ahead)
    preceded |= any_listed(long_list, None, lambda cells: np.where(
        long_rows, best.take(cells), best_long.take(cells)) < place[:, None])
    winners = pending[~blocked & room & ~preceded]
    veh.granted[winners] = nxt.take(winners)

  ungranted = approaching & (veh.granted != nxt)
  stop_gap = np.full(n, np.inf)
  reason = np.full(n, JUNCTION, np.int8)
  reason[light_stops] = LIGHT
  reason[stop_sign] = STOP_SIGN  # the stop and the wait for a gap after it
  binding = ungranted & (in_window | light_stops | (stop_sign & ~veh.halted))
  stop_gap[binding] = front_to_line[binding] - STOP_MARGIN_M
  # Held at the line whatever the distance (the hard guarantee of the docstring).
  hold = np.where(ungranted, front_to_line - 0.05, np.inf)
  return stop_gap, reason, hold


# ---------------------------------------------------------------- crosswalks


def crossing_table(veh: Vehicles, network: net_lib.LaneNetwork,
                   offsets: np.ndarray):
  """Crosswalk crossings on the current and next lane of each vehicle.

  Returns (N, 2 * MAX_CROSSINGS) arrays: crosswalk (-1 none), path distance from
  the vehicle centre to where the crossing begins and ends [m], and the crossing
  point along the pedestrian edge [m].
  """
  n = len(veh.s)
  lanes = veh.route[:, :2]
  take = lambda table: table.take(lanes, axis=0).reshape(n, -1)
  reach = np.repeat(offsets[:, :2], network.crossing_s_in.shape[1], axis=1)
  return (take(network.crossing_crosswalk),
          reach + take(network.crossing_s_in),
          reach + take(network.crossing_s_out), take(network.crossing_u))


def committed_crossings(veh: Vehicles, table, num_scenes: int,
                        num_crosswalks: int) -> np.ndarray:
  """(S, NC) bool crosswalks a vehicle is on or can no longer stop before."""
  cw, start, end, _ = table
  half = 0.5 * veh.length[:, None]
  v = veh.v[:, None]
  # A vehicle held at its stop line (front ~1 m before the crossing) is not
  # committed: walkers may pass in front of it.
  reach = v * v / (2.0 * YELLOW_DECELERATION) + 0.3 * v + 0.8
  committed = (cw >= 0) & (start - half < reach) & (end + half + 0.5 > 0.0)
  committed_map = np.zeros(num_scenes * num_crosswalks, bool)
  cell = _nonzero(committed)
  committed_map[veh.scene.take(cell // cw.shape[1]) * num_crosswalks
                + cw.reshape(-1).take(cell)] = True
  return committed_map.reshape(num_scenes, num_crosswalks)


def crosswalk_stops(veh: Vehicles, table, hull_low: np.ndarray,
                    hull_high: np.ndarray,
                    network: net_lib.LaneNetwork) -> np.ndarray:
  """(N,) gap to the nearest crossing whose band a pedestrian still has to cross.

  hull_low, hull_high: (S, NC) the span along each crossing edge that pedestrians
  on it will still walk over (low > high when nobody is on it).
  """
  cw, start, end, u = table
  cell = (veh.scene * hull_low.shape[1])[:, None] + np.maximum(cw, 0)
  band = 0.5 * network.width.take(veh.route[:, 0])[:, None] + 1.5
  low = hull_low.reshape(-1).take(cell)
  high = hull_high.reshape(-1).take(cell)
  conflict = (cw >= 0) & (u + band > low) & (u - band < high)
  front_to_start = start - 0.5 * veh.length[:, None]
  ahead = front_to_start > -0.5  # not yet on the crossing
  gaps = np.where(conflict & ahead, front_to_start - STOP_MARGIN_M, np.inf)
  nearest = gaps[:, 0]
  for k in range(1, gaps.shape[1]):  # column by column: fast on a short axis
    nearest = np.minimum(nearest, gaps[:, k])
  return nearest


# ------------------------------------------------------------------ dynamics


def idm_interaction(veh: Vehicles, gap: np.ndarray, obstacle_speed: np.ndarray,
                    stop_point=False) -> np.ndarray:
  """(..., N) IDM braking term -a (s*/s)^2 for obstacles at `gap` (..., N) [m].

  A vehicle comes to rest its jam gap behind a leader; for a stop point (a line,
  a crosswalk) it should rest at the point itself, so the jam gap is added.
  stop_point: bool, or (..., 1) bool per row of obstacles.
  """
  v = veh.v
  dv = v - obstacle_speed
  s_star = veh.min_gap + np.maximum(
      0.0, v * veh.headway + v * dv / (2.0 * np.sqrt(veh.max_accel
                                                       * veh.comfort_decel)))
  distance = np.where(stop_point, gap + veh.min_gap, gap)
  ratio = s_star / np.maximum(distance, 0.1)
  return np.where(np.isfinite(gap), -veh.max_accel * ratio * ratio, 0.0)


def free_acceleration(veh: Vehicles, target: np.ndarray) -> np.ndarray:
  """(N,) IDM free-road term towards the target speed (N,) [m/s^2]."""
  ratio = veh.v / np.maximum(target, 0.1)
  return np.maximum(veh.max_accel * (1.0 - ratio ** 4), -veh.comfort_decel)


def anticipated_target(veh: Vehicles, network: net_lib.LaneNetwork,
                       offsets: np.ndarray) -> np.ndarray:
  """(N,) desired speed, lowered ahead of slower lanes (turns) on the route."""
  limits = network.speed_limit.take(veh.route)
  target = desired_speed(veh, limits[:, 0])
  for k in range(1, ROUTE):
    ahead = desired_speed(veh, limits[:, k])
    distance = np.maximum(offsets[:, k] - 0.5 * veh.length, 0.0)
    target = np.minimum(target, np.sqrt(ahead ** 2 + 2.0 * veh.comfort_decel
                                        * distance))
  return target


def advance(veh: Vehicles, accel: np.ndarray, limit: np.ndarray,
            limit_speed: np.ndarray):
  """New (s, v, applied accel) after DT, never beyond `limit` (N,) path metres.

  limit_speed: speed to take when held at the limit (the leader's, or 0).
  """
  lagged = np.where(
      veh.response_time > 0,
      veh.accel + (accel - veh.accel) * np.minimum(
          1.0, DT / np.maximum(veh.response_time, 1e-3)), accel)
  # Emergencies skip the lag: humans stamp on the brake.
  applied = np.where(accel < -3.0, np.minimum(accel, lagged), lagged)
  applied = np.minimum(np.maximum(applied, -MAX_DECELERATION), 3.0)
  v_new = np.maximum(veh.v + applied * DT, 0.0)
  ds = 0.5 * (veh.v + v_new) * DT
  held = ds > limit
  ds = np.where(held, np.maximum(limit, 0.0), ds)
  v_new = np.where(held, np.minimum(v_new, limit_speed), v_new)
  return veh.s + ds, v_new, (v_new - veh.v) / DT


def step_vehicles(veh: Vehicles, context: TrafficContext, colours: np.ndarray,
                  hull: tuple[np.ndarray, np.ndarray], step: int,
                  positions: LanePositions, offsets: np.ndarray,
                  table) -> Vehicles:
  """Vehicles after DT (junctions, IDM, next lanes); leavers are dropped."""
  network = context.network
  gap, leader_speed, _ = find_leaders(veh, context, positions, offsets)
  stop_gap, stop_reason, hold = junction_control(veh, context, colours, positions,
                                                 gap, step)
  cross_gap = crosswalk_stops(veh, table, hull[0], hull[1], network)
  target = anticipated_target(veh, network, offsets)
  # The leader, the stop line and the crosswalk, in one pass.
  obstacle_speed = np.zeros((3, len(gap)))
  obstacle_speed[0] = leader_speed
  leader_term, line_term, crossing_term = idm_interaction(
      veh, np.stack([gap, stop_gap, cross_gap]), obstacle_speed,
      stop_point=np.array([[False], [True], [True]]))
  strongest = np.minimum(np.minimum(leader_term, line_term), crossing_term)
  accel = free_acceleration(veh, target) + strongest
  binding = strongest < -0.05
  # The first of the equally strongest terms names the reason.
  veh.reason[:] = np.where(
      ~binding, FREE, np.where(leader_term == strongest, LEADER, np.where(
          line_term == strongest, stop_reason, PEDESTRIAN)))

  limit = np.minimum(np.minimum(gap - 0.3, hold), cross_gap + STOP_MARGIN_M - 0.3)
  limit_speed = np.where(gap - 0.3 <= np.minimum(hold, cross_gap), leader_speed,
                         0.0)
  veh.s[:], veh.v[:], veh.accel[:] = advance(veh, accel, limit, limit_speed)
  return _leave_finished_lanes(veh, context)


def _leave_finished_lanes(veh: Vehicles, context: TrafficContext) -> Vehicles:
  network = context.network
  gone = np.zeros(len(veh), bool)
  for _ in range(2):  # at most one lane per step in practice; two to be safe
    length = network.length.take(veh.route[:, 0])
    done = _nonzero(veh.s >= length)
    if len(done) == 0:
      break
    veh.s[done] -= length[done]
    veh.prev_lane[done] = veh.route[done, 0]
    veh.route[done, :-1] = veh.route[done, 1:]
    scene, slot = veh.scene[done], veh.slot[done]
    ego = slot == 0
    new_lane = choose_successors(context, scene, slot, veh.route[done, -2],
                                 veh.choices[done])
    ego_next = context.ego_route_next[scene]
    ego_lane = context.ego_route[scene, np.minimum(
        ego_next, context.ego_route.shape[1] - 1)]
    planned = ego & (ego_next < context.ego_route.shape[1])
    new_lane = np.where(planned, ego_lane, new_lane)
    context.ego_route_next[scene[ego]] += 1
    veh.route[done, -1] = new_lane
    veh.choices[done] += 1
    entered_segment = network.kind[veh.route[done, 0]] == cm.SEGMENT
    veh.granted[done[entered_segment]] = -1
    veh.halted[done[entered_segment]] = False
    veh.wait_since[done[entered_segment]] = -1
    gone[done] |= ~context.region[scene, veh.route[done, 0]] & ~ego
  return select(veh, ~gone) if gone.any() else veh


def first_on_lanes(veh: Vehicles, num_lanes: int, scene: np.ndarray,
                   lane: np.ndarray) -> np.ndarray:
  """(n,) index of the first vehicle on `lane` (n,) >= 0 of `scene` (n,), -1 if
  none.

  What `LanePositions(veh, num_lanes).first_on_lane` gives, sorting only the
  vehicles on the lanes asked about (a few entry lanes, when vehicles arrive).
  """
  group = veh.scene * num_lanes + veh.route[:, 0]
  asked = np.asarray(scene) * num_lanes + lane
  # A table of the asked (scene, lane) cells: what np.isin finds, without its
  # sorting (it is called a few times every step).
  marked = np.zeros(max(int(group.max(initial=0)), int(asked.max(initial=0)))
                    + 1, bool)
  marked[asked] = True
  rows = marked.take(group).nonzero()[0]
  if len(rows) == 0:
    return np.full(np.shape(asked), -1)
  # Along each lane; equal keys keep their row order (as in LanePositions).
  rows = rows[np.argsort(group[rows] * _KEY_SPAN + veh.s[rows], kind="stable")]
  on = group[rows]  # sorted, so the first of each lane is found by bisection
  pos = np.minimum(np.searchsorted(on, asked), len(on) - 1)
  return np.where(on.take(pos) == asked, rows.take(pos), -1)


def spawn_arrivals(veh: Vehicles, context: TrafficContext,
                   next_slot: np.ndarray, step: int) -> Vehicles:
  """The vehicles plus those arriving from outside the region at its entries
  (where the entry lane has room and no vehicle is on a connector into it)."""
  network = context.network
  arrives = context.arrivals[step] if step < len(context.arrivals) else []
  if len(arrives) == 0:
    return veh
  scene, lane = context.entry_scene[arrives], context.entry_lane[arrives]
  first = first_on_lanes(veh, network.num_lanes, scene, lane)
  f = np.maximum(first, 0)
  rear = np.where(first >= 0, veh.s[f] - 0.5 * veh.length[f], np.inf)
  room = rear > 18.0
  # Nor while a vehicle is about to enter the lane from a connector into it
  # (an entry lane may also be reached from inside the region).
  preds = network.predecessors.take(lane, axis=0)
  for k in range(preds.shape[1]):
    has = _nonzero(room & (preds[:, k] >= 0))
    if len(has):
      room[has] &= first_on_lanes(veh, network.num_lanes, scene[has],
                                  preds[has, k]) < 0
  scene, lane, rear = scene[room], lane[room], rear[room]
  if len(scene) == 0:
    return veh
  rank = np.zeros(len(scene), int)
  for k in range(1, len(scene)):  # several arrivals in one scene at one step
    rank[k] = rank[k - 1] + 1 if scene[k] == scene[k - 1] else 0
  slot = next_slot[scene] + rank
  fits = slot < context.capacity[scene]
  scene, lane, slot, rear = scene[fits], lane[fits], slot[fits], rear[fits]
  if len(slot) == 0:
    return veh
  np.add.at(next_slot, scene, 1)
  kind = draw_kind(context, scene, slot, network.outermost[lane])
  route = plan_routes(context, scene, slot, lane)
  speed = np.minimum(0.8 * network.speed_limit[lane],
                     np.sqrt(2.0 * 1.5 * np.maximum(np.minimum(rear, 100.0)
                                                    - 12.0, 0.0)))
  arrivals = new_vehicles(context, scene, slot, route,
                          np.full(len(slot), 3.5), speed, kind)
  return concatenate(veh, arrivals)


def draw_kind(context: TrafficContext, scene: np.ndarray, slot: np.ndarray,
              outermost: np.ndarray) -> np.ndarray:
  """(n,) kinds of vehicles (scene, slot) (n,) from the traffic mix; cyclists
  only in kerb lanes (outermost (n,) bool)."""
  u = context.draws.kind.reshape(-1).take(context.draws.cells(scene, slot))
  cum = np.cumsum(agent_types.VEHICLE_MIX)
  kinds = np.array(agent_types.VEHICLE_KINDS, np.int8)[
      np.minimum((u[:, None] >= cum).sum(axis=1), len(cum) - 1)]
  return np.where((kinds == agent_types.CYCLIST) & ~outermost,
                  agent_types.CAR, kinds).astype(np.int8)


def plan_routes(context: TrafficContext, scene: np.ndarray, slot: np.ndarray,
                lane: np.ndarray) -> np.ndarray:
  """(n, ROUTE) routes starting on `lane` (n,), choices keyed by (scene, slot)."""
  route = np.zeros((len(slot), ROUTE), np.int32)
  route[:, 0] = lane
  for k in range(1, ROUTE):
    route[:, k] = choose_successors(context, scene, slot, route[:, k - 1],
                                    np.full(len(slot), -k))
  return route
