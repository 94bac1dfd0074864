"""The expert ego: a human-like driver with its own habits in every scene.

The ego drives with the same rules as all traffic (`traffic.py`: IDM car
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
* a route through several junctions, fixed before the scene starts.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic import traffic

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
      wobble_phase=2.0 * np.pi * u(10))


def apply_style(veh: traffic.Vehicles, style: ExpertStyle) -> None:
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
      np.sin(phase) + 0.3 * np.sin(2.7 * phase + 1.0))


def plan_route(network, scene_key: int, start_lane: int) -> np.ndarray:
  """(ROUTE_LANES,) lanes from `start_lane` on, choosing at random at forks."""
  route = np.zeros(ROUTE_LANES, np.int32)
  route[0] = start_lane
  for k in range(1, ROUTE_LANES):
    lane = route[k - 1]
    u = counter_random.uniform(scene_key, _STREAM_HABITS, 100 + k)
    cum = network.successor_cum_weight[lane]
    pick = min(int((u >= cum).sum()), network.successors.shape[1] - 1)
    route[k] = network.successors[lane, pick]
  return route


# Expert events: a frame is in an event when the binding constraint and the
# motion agree (braking, or standing); an event is counted where it begins.
BRAKE_FOR_LEADER_MPS2 = -1.0
STANDING_MPS = 0.3


def scene_events(reason: np.ndarray, speed: np.ndarray,
                 accel: np.ndarray) -> dict:
  """What the expert did in one scene, from its per-frame log (F,) arrays.

  Args:
    reason: (F,) `traffic.REASONS` index binding the ego from frame f to f + 1.
    speed: (F,) [m/s]; accel: (F,) applied acceleration [m/s^2].

  Returns:
    counts of event onsets: brake_for_leader (braking harder than 1 m/s^2
    because of the vehicle ahead), stop_at_light, stop_at_stop_sign,
    yield_at_junction (giving way to cross or oncoming traffic),
    yield_to_pedestrian (braking or standing for a walker), and the fraction
    of frames bound by each reason.
  """
  standing = speed < STANDING_MPS
  braking = accel < -0.5
  active = {
      "brake_for_leader": (reason == traffic.LEADER)
                          & (accel < BRAKE_FOR_LEADER_MPS2),
      "stop_at_light": (reason == traffic.LIGHT) & standing,
      "stop_at_stop_sign": (reason == traffic.STOP_SIGN) & standing,
      "yield_at_junction": (reason == traffic.JUNCTION) & (standing | braking),
      "yield_to_pedestrian": (reason == traffic.PEDESTRIAN)
                             & (standing | braking),
  }
  events = {}
  for name, on in active.items():
    onsets = on & ~np.concatenate([[False], on[:-1]])
    events[name] = int(onsets.sum())
  counts = np.bincount(reason, minlength=len(traffic.REASONS))
  events["frames_by_reason"] = {
      name: float(counts[i]) / len(reason) for i, name in enumerate(
          traffic.REASONS)}
  return events
