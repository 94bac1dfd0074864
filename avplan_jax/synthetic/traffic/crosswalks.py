"""Crosswalks: vehicles stop for pedestrians who have not yet crossed their lane."""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic.traffic import network as net_lib
from avplan_jax.synthetic.traffic import vehicles


def crossing_table(
    veh: vehicles.Vehicles, network: net_lib.LaneNetwork, offsets: np.ndarray
):
  """Crosswalk crossings on the current and next lane of each vehicle.

  Returns (N, 2 * MAX_CROSSINGS) arrays: crosswalk (-1 none), path distance from
  the vehicle centre to where the crossing begins and ends [m], and the crossing
  point along the pedestrian edge [m].
  """
  n = len(veh.s)
  lanes = veh.route[:, :2]
  take = lambda table: table.take(lanes, axis=0).reshape(n, -1)
  reach = np.repeat(offsets[:, :2], network.crossing_s_in.shape[1], axis=1)
  return (
      take(network.crossing_crosswalk),
      reach + take(network.crossing_s_in),
      reach + take(network.crossing_s_out),
      take(network.crossing_u),
  )


def committed_crossings(
    veh: vehicles.Vehicles, table, num_scenes: int, num_crosswalks: int
) -> np.ndarray:
  """(S, NC) bool crosswalks a vehicle is on or can no longer stop before."""
  cw, start, end, _ = table
  half = 0.5 * veh.length[:, None]
  v = veh.v[:, None]
  # A vehicle held at its stop line (front ~1 m before the crossing) is not
  # committed: walkers may pass in front of it.
  reach = v * v / (2.0 * vehicles.YELLOW_DECELERATION) + 0.3 * v + 0.8
  committed = (cw >= 0) & (start - half < reach) & (end + half + 0.5 > 0.0)
  committed_map = np.zeros(num_scenes * num_crosswalks, bool)
  cell = vehicles.nonzero_indices(committed)
  committed_map[
      veh.scene.take(cell // cw.shape[1]) * num_crosswalks
      + cw.reshape(-1).take(cell)
  ] = True
  return committed_map.reshape(num_scenes, num_crosswalks)


def crosswalk_stops(
    veh: vehicles.Vehicles,
    table,
    hull_low: np.ndarray,
    hull_high: np.ndarray,
    network: net_lib.LaneNetwork,
) -> np.ndarray:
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
  gaps = np.where(
      conflict & ahead, front_to_start - vehicles.STOP_MARGIN_M, np.inf
  )
  nearest = gaps[:, 0]
  for k in range(1, gaps.shape[1]):  # column by column: fast on a short axis
    nearest = np.minimum(nearest, gaps[:, k])
  return nearest
