"""Traffic-light cycles: light colours and pedestrian walk permission over time.

A signalised junction runs [axis 0 green, yellow, all-red, axis 1 green, yellow,
all-red] and repeats, shifted by its offset (`CityMap.junction_plan`,
`junction_offset`). Every scene runs on its own clock, so scenes drawn at the same
place see different phases.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic import city_map as cm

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


def _junction_phase(city: cm.CityMap, junction: np.ndarray,
                    time_s: np.ndarray):
  """`_axis_phase` of the junctions of elements `junction` (K,), computed once
  per distinct junction (several lights and crosswalks share one).

  Returns since (S, K, 2), green (K, 2), yellow (K,) as `_axis_phase`.
  """
  distinct, element_of = np.unique(junction, return_inverse=True)
  since, green, yellow = _axis_phase(city.junction_plan[distinct],
                                     city.junction_offset[distinct], time_s)
  return since[:, element_of], green[element_of], yellow[element_of]


def light_colours(city: cm.CityMap, time_s: np.ndarray) -> np.ndarray:
  """(S, NT) int8 colour (cm.RED/YELLOW/GREEN) of every light at scene clocks (S,)."""
  since, green, yellow = _junction_phase(city, city.light_junction, time_s)
  axis = city.light_axis
  lights = np.arange(len(axis))
  mine = since[:, lights, axis]  # (S, NT)
  my_green = green[lights, axis]
  colour = np.full(mine.shape, cm.RED, np.int8)
  colour[mine < my_green + yellow] = cm.YELLOW
  colour[mine < my_green] = cm.GREEN
  return colour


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
  since, green, _ = _junction_phase(city, city.crosswalk_junction[signalised],
                                    time_s)
  k = np.arange(len(since[0]))
  mine = since[:, k, axis[signalised]]
  allowed[:, signalised] = mine < green[k, axis[signalised]] - WALK_MIN_REMAINING_S
  return allowed
