"""Traffic-light cycles: light colours and pedestrian walk permission over time.

A signalised junction runs [axis 0 green, yellow, all-red, axis 1 green, yellow,
all-red] and repeats, shifted by its offset (`CityMap.junction_plan`,
`junction_offset`). Every scene runs on its own clock, so scenes drawn at the same
place see different phases.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic.city import city_map as cm

WALK_MIN_REMAINING_S = 6.0  # pedestrians do not start crossing late in a green


def _axis_phase(plan: np.ndarray, offset: np.ndarray, time_s: np.ndarray):
  """Time into each axis's green [s] and the axis green lengths.

  Args:
    plan: (K, 4) [green 0, green 1, yellow, all-red] of each element's junction.
    offset: (K,) cycle offsets [s].
    time_s: (S,) scene clocks [s].

  Returns:
    since: (S, K, 2) time since the start of each axis's green, in [0, cycle).
    green: (K, 2) green length of each axis; yellow: (K,) yellow length.
  """
  green = plan[:, :2]
  yellow, all_red = plan[:, 2], plan[:, 3]
  cycle = green.sum(axis=1) + 2.0 * (yellow + all_red)
  phase = (time_s[:, None] + offset[None]) % cycle
  start_1 = green[:, 0] + yellow + all_red
  since_0 = phase
  since_1 = (phase - start_1) % cycle
  return np.stack([since_0, since_1], -1), green, yellow


def _junction_phase(city: cm.CityMap, junction: np.ndarray, time_s: np.ndarray):
  """`_axis_phase` of the distinct junctions of elements `junction` (K,).

  Several lights and crosswalks share a junction: its phase is computed once.

  Returns since (S, J, 2), green (J, 2), yellow (J,) of J distinct junctions,
  and element_of (K,) the distinct junction of each element.
  """
  distinct, element_of = np.unique(junction, return_inverse=True)
  since, green, yellow = _axis_phase(
      city.junction_plan[distinct], city.junction_offset[distinct], time_s
  )
  return since, green, yellow, element_of


def light_colours(city: cm.CityMap, time_s: np.ndarray) -> np.ndarray:
  """(S, NT) int8 colour (cm.RED/YELLOW/GREEN) of every light at scene clocks (S,)."""
  since, green, yellow, junction = _junction_phase(
      city, city.light_junction, time_s
  )
  axis = city.light_axis
  mine = since[:, junction, axis]  # (S, NT)
  my_green = green[junction, axis]
  colour = np.full(mine.shape, cm.RED, np.int8)
  colour[mine < my_green + yellow[junction]] = cm.YELLOW
  colour[mine < my_green] = cm.GREEN
  return colour


def green_window(city: cm.CityMap, light: int) -> tuple[float, float, float]:
  """(start [s] in [0, cycle), length [s], cycle [s]) of light `light`'s green:
  it is green at times start + k * cycle + [0, length) for every integer k."""
  junction = city.light_junction[light]
  axis = city.light_axis[light]
  green = city.junction_plan[junction, :2]
  yellow, all_red = city.junction_plan[junction, 2:]
  cycle = green.sum() + 2.0 * (yellow + all_red)
  phase_start = 0.0 if axis == 0 else green[0] + yellow + all_red
  start = (phase_start - city.junction_offset[junction]) % cycle
  return float(start), float(green[axis]), float(cycle)


def walk_allowed(city: cm.CityMap, time_s: np.ndarray) -> np.ndarray:
  """(S, NC) bool: pedestrians may start to cross each crosswalk now.

  At signalised junctions walkers go with the green of the axis they walk
  alongside, and only while enough of it remains; elsewhere they may always go
  (vehicles yield, and walkers wait for approaching vehicles themselves).
  """
  axis = city.crosswalk_walk_axis
  allowed = np.ones((len(time_s), len(axis)), bool)
  signalised = axis >= 0
  if not signalised.any():
    return allowed
  since, green, _, junction = _junction_phase(
      city, city.crosswalk_junction[signalised], time_s
  )
  walk_axis = axis[signalised]
  mine = since[:, junction, walk_axis]
  allowed[:, signalised] = (
      mine < green[junction, walk_axis] - WALK_MIN_REMAINING_S
  )
  return allowed
