"""The vehicles of a batch of scenes, their constants and random draws.

Every vehicle lives in lane coordinates: a short route of upcoming lanes
(`route[:, 0]` is the current one), the arc length `s` of its centre along the
current lane, and a lateral offset.

Vehicles of a batch of scenes live in flat arrays of the vehicles present (N),
each with its scene and slot (its identity within the scene; slot 0 is the ego,
and the first S rows are the egos of scenes 0..S-1). Arrivals are appended and
departures removed, so the arrays never hold empty slots.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.data import conventions
from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.traffic import network as net_lib

DT = 1.0 / conventions.FRAME_RATE_HZ  # [s] one simulation step per logged frame
ROUTE = 4  # lanes known ahead, the current one included
LOOKAHEAD_M = 150.0
KEY_SPAN = 1024.0  # > any lane length: (scene, lane, s) -> one sortable float
MAX_DECELERATION = 8.0  # physical braking limit [m/s^2]
YELLOW_DECELERATION = 3.0  # stop on yellow if it needs less than this [m/s^2]
STOP_MARGIN_M = (
    1.0  # front bumper stops this far before a stop line / crosswalk
)

# Why a vehicle's acceleration is what it is (the binding constraint).
FREE, LEADER, LIGHT, JUNCTION, STOP_SIGN, PEDESTRIAN = range(6)
REASONS = ("free", "leader", "light", "junction", "stop_sign", "pedestrian")

# Random streams (`counter_random` keys) of the vehicles' draws.
STREAM_CHOICE = 11  # route choices
STREAM_PARAMS = 12  # sizes, habits and kind
STREAM_LATERAL = 13  # preferred lane offset
STREAM_ARRIVAL = 21  # arrivals per entry lane and step (`arrivals.py`)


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
  return Vehicles(
      **{
          name: getattr(veh, name).take(rows, axis=0)
          for name in _VEHICLE_FIELDS
      }
  )


def concatenate(first: Vehicles, second: Vehicles) -> Vehicles:
  return Vehicles(
      **{
          name: np.concatenate([getattr(first, name), getattr(second, name)])
          for name in _VEHICLE_FIELDS
      }
  )


PLANNED_CHOICES = ROUTE - 1  # choices -1 .. -(ROUTE - 1) plan a new route
TABLED_CHOICES = 32  # route choices per slot drawn ahead; later ones hashed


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
  choices = np.arange(-PLANNED_CHOICES, TABLED_CHOICES)
  return SlotDraws(
      params=counter_random.uniform(key, slot, STREAM_PARAMS, np.arange(10)),
      lateral=counter_random.normal(key[..., 0], slot[..., 0], STREAM_LATERAL),
      kind=counter_random.uniform(key[..., 0], slot[..., 0], STREAM_PARAMS, 99),
      choice=counter_random.uniform(key, slot, choices, STREAM_CHOICE),
  )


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


def nonzero_indices(mask: np.ndarray) -> np.ndarray:
  """Flat indices where the bool array `mask` is true: np.flatnonzero without
  its Python-level overhead (which counts on the many small masks of a step)."""
  return mask.ravel().nonzero()[0]


def desired_speed(veh: Vehicles, limit: np.ndarray) -> np.ndarray:
  """(N,) desired speed on lanes with speed limit (N,) [m/s]."""
  return np.minimum(veh.speed_factor * limit, veh.speed_cap)
