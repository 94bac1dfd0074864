"""The expert ego: a human-like driver with its own habits in every scene.

The ego drives with the same rules as all traffic (`traffic/traffic.py`: IDM car
following that looks several lanes ahead, so it eases off for a stopped queue far
away; lights; stop signs; giving way to cross traffic at unsignalised junctions;
yielding to pedestrians on crosswalks), which keeps it collision-free by
construction. What makes it an individual human, drawn per scene:

* habits: desired speed relative to the limit, time headway, jam gap, how hard it
  accelerates, how gently it likes to brake, which gaps in cross traffic it
  accepts (more cautious than the average driver);
* a reaction lag: the applied acceleration follows the wanted one with a first
  order lag of 0.2-0.6 s (hard braking is not delayed);
* its place in the lane: a constant offset plus a slow wobble of a few
  centimetres to a couple of decimetres;
* a route through several junctions, fixed before the scene starts, that keeps
  to the main roads as a fleet's drives do (it starts on, and turns into,
  lanes of a junction's major approach more often than minor ones, which have
  the stop signs and the short greens).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.traffic import vehicles

ROUTE_LANES = 16  # enough for the longest drive of a scene
EGO_SLOT = 0
_STREAM_HABITS = 41


@dataclasses.dataclass
class ExpertStyle:
  """Per-scene driving style (S,) arrays; see the module docstring."""

  speed_factor: np.ndarray
  headway: np.ndarray
  min_gap: np.ndarray
  max_accel: np.ndarray
  comfort_decel: np.ndarray
  gap_acceptance: np.ndarray
  response_time: np.ndarray
  lane_offset: np.ndarray
  wobble_amplitude: np.ndarray
  wobble_period: np.ndarray
  wobble_phase: np.ndarray


def draw_styles(scene_key: np.ndarray) -> ExpertStyle:
  """Styles for scenes with random keys (S,), independent of the batch."""
  u = lambda k: counter_random.uniform(scene_key, _STREAM_HABITS, k)
  return ExpertStyle(
      speed_factor=0.82 + 0.23 * u(0),
      headway=1.2 + 1.0 * u(1),
      min_gap=2.0 + 1.5 * u(2),
      max_accel=0.9 + 0.9 * u(3),
      comfort_decel=1.5 + 1.3 * u(4),
      gap_acceptance=4.5 + 2.0 * u(5),
      response_time=0.2 + 0.4 * u(6),
      lane_offset=0.15 * counter_random.normal(scene_key, _STREAM_HABITS, 7),
      wobble_amplitude=0.03 + 0.17 * u(8),
      wobble_period=3.0 + 6.0 * u(9),
      wobble_phase=2.0 * np.pi * u(10),
  )


def apply_style(veh: vehicles.Vehicles, style: ExpertStyle) -> None:
  """Gives each scene's ego (the first S rows) its style, in place."""
  ego = np.arange(len(style.headway))
  veh.speed_factor[ego] = style.speed_factor
  veh.speed_cap[ego] = np.inf
  veh.headway[ego] = style.headway
  veh.min_gap[ego] = style.min_gap
  veh.max_accel[ego] = style.max_accel
  veh.comfort_decel[ego] = style.comfort_decel
  veh.gap_acceptance[ego] = style.gap_acceptance
  veh.response_time[ego] = style.response_time
  veh.lateral[ego] = style.lane_offset


def lane_offset(style: ExpertStyle, time_s: float) -> np.ndarray:
  """(S,) the ego's offset left of its lane centre at time_s [m]."""
  phase = 2.0 * np.pi * time_s / style.wobble_period + style.wobble_phase
  return style.lane_offset + style.wobble_amplitude * (
      np.sin(phase) + 0.3 * np.sin(2.7 * phase + 1.0)
  )


# How much less often the expert drives a lane of a minor approach (stop sign,
# or the shorter green of a light) than one of the major road, at a fork.
MINOR_ROAD_WEIGHT = 0.25


def on_major_road(network) -> np.ndarray:
  """(NL,) bool lanes on a junction's major approach: a segment whose junction
  connectors leave a major approach; a connector that leads onto such a
  segment; lanes at the map's edge (no junction ahead) count as major."""
  succ = network.successors[:, 0]
  major = np.where(succ >= 0, network.major.take(np.maximum(succ, 0)), True)
  segment = network.kind == 0  # city_map.SEGMENT
  return np.where(segment, major, major.take(np.maximum(succ, 0)))


def road_weights(network, lanes: np.ndarray) -> np.ndarray:
  """(...) the expert's relative preference for driving `lanes` (...)."""
  return np.where(on_major_road(network).take(lanes), 1.0, MINOR_ROAD_WEIGHT)


def route_cum_weights(network) -> np.ndarray:
  """(NL, MAX_SUCCESSORS) the expert's cumulative choice probabilities: the
  traffic's movement weights times the road preference of each successor."""
  successors = network.successors
  movement = np.diff(network.successor_cum_weight, axis=1, prepend=0.0)
  weights = np.where(
      successors >= 0,
      np.minimum(movement, 1.0)
      * road_weights(network, np.maximum(successors, 0)),
      0.0,
  )
  cum = np.cumsum(weights, axis=1) / np.maximum(
      weights.sum(axis=1, keepdims=True), 1e-9
  )
  return np.where(successors >= 0, cum, 2.0)  # padding: never chosen


def plan_route(
    network,
    scene_key: int,
    start_lane: int,
    cum_weights: np.ndarray | None = None,
) -> np.ndarray:
  """(ROUTE_LANES,) lanes from `start_lane` on, choosing at random at forks.

  cum_weights: `route_cum_weights(network)` (computed if None).
  """
  if cum_weights is None:
    cum_weights = route_cum_weights(network)
  route = np.zeros(ROUTE_LANES, np.int32)
  route[0] = start_lane
  for k in range(1, ROUTE_LANES):
    lane = route[k - 1]
    u = counter_random.uniform(scene_key, _STREAM_HABITS, 100 + k)
    pick = min(
        int((u >= cum_weights[lane]).sum()), network.successors.shape[1] - 1
    )
    route[k] = network.successors[lane, pick]
  return route


# Expert events: a frame is in an event when the binding constraint and the
# motion agree (braking, or standing); an event is counted where it begins.
BRAKE_FOR_LEADER_MPS2 = -1.0
STANDING_MPS = 0.3


def manoeuvres(lane: np.ndarray, network) -> dict:
  """Junction manoeuvres the expert began in one scene, from its lanes (F,).

  A manoeuvre is counted when the ego enters a connector: left_turn,
  unprotected_left_turn (a left turn at a light that must give way to
  oncoming traffic, green for both), right_turn, and merge (a turn off a
  minor approach of an unsignalised junction into the major road's traffic,
  which it must give way to).
  """
  lane = np.asarray(lane)
  entered = lane[1:][lane[1:] != lane[:-1]]
  entered = entered[network.kind.take(entered) == 1]  # city_map.CONNECTOR
  movement = network.movement.take(entered)
  gives_way = (network.yields_list.take(entered, axis=0) >= 0).any(axis=1)
  signalised = network.light.take(network.predecessors[entered, 0]) >= 0
  left, right = movement == 1, movement == 2  # city_map.LEFT, RIGHT
  return {
      "left_turn": int(left.sum()),
      "unprotected_left_turn": int((left & signalised & gives_way).sum()),
      "right_turn": int(right.sum()),
      "merge": int(
          (
              (left | right)
              & ~signalised
              & gives_way
              & ~network.major.take(entered)
          ).sum()
      ),
  }


def lane_changes(lane: np.ndarray, network) -> int:
  """Lane changes the expert began in one scene, from its lanes (F,): a move
  from one street lane straight onto another (a drive along the street goes
  through a junction's connector first)."""
  lane = np.asarray(lane)
  moved = lane[1:] != lane[:-1]
  street = network.kind.take(lane) == 0  # city_map.SEGMENT
  return int((moved & street[1:] & street[:-1]).sum())


def scene_events(
    reason: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    lane: np.ndarray | None = None,
    network=None,
) -> dict:
  """What the expert did in one scene, from its per-frame log (F,) arrays.

  Args:
    reason: (F,) `vehicles.REASONS` index binding the ego from frame f to f + 1.
    speed: (F,) [m/s]; accel: (F,) applied acceleration [m/s^2].
    lane: (F,) the ego's lane, with `network` its `LaneNetwork`: adds the
      `manoeuvres`.

  Returns:
    counts of event onsets: brake_for_leader (braking harder than 1 m/s^2
    because of the vehicle ahead), stop_at_light, stop_at_stop_sign,
    yield_at_junction (giving way to cross or oncoming traffic),
    yield_to_pedestrian (braking or standing for a walker), the manoeuvres
    (with lane), lane_change (with lane, `lane_changes`), and the fraction
    of frames bound by each reason.
  """
  standing = speed < STANDING_MPS
  braking = accel < -0.5
  active = {
      "brake_for_leader": (reason == vehicles.LEADER)
      & (accel < BRAKE_FOR_LEADER_MPS2),
      "stop_at_light": (reason == vehicles.LIGHT) & standing,
      "stop_at_stop_sign": (reason == vehicles.STOP_SIGN) & standing,
      "yield_at_junction": (reason == vehicles.JUNCTION) & (standing | braking),
      "yield_to_pedestrian": (reason == vehicles.PEDESTRIAN)
      & (standing | braking),
  }
  events = {}
  for name, on in active.items():
    onsets = on & ~np.concatenate([[False], on[:-1]])
    events[name] = int(onsets.sum())
  if lane is not None:
    events.update(manoeuvres(lane, network))
    events["lane_change"] = lane_changes(lane, network)
  counts = np.bincount(reason, minlength=len(vehicles.REASONS))
  events["frames_by_reason"] = {
      name: float(counts[i]) / len(reason)
      for i, name in enumerate(vehicles.REASONS)
  }
  return events
