"""Perception of leaders: the first vehicle ahead of each vehicle on its route.

Includes the first vehicles on the next lanes and on sibling connectors that
still overlap the vehicle's path.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.traffic import network as net_lib
from avplan_jax.synthetic.traffic import vehicles


class LanePositions:
  """Active vehicles sorted by (scene, lane, s) for "first vehicle ahead" queries.

  Vehicle arc lengths are never negative (vehicles start at s > 0 and only move
  forward), which `first_on_lane` relies on.
  """

  def __init__(self, veh: vehicles.Vehicles, num_lanes: int):
    self.num_lanes = num_lanes
    group = veh.scene * num_lanes + veh.route[:, 0]
    key = group * vehicles.KEY_SPAN + veh.s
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
    base = (scene * self.num_lanes + np.maximum(lane, 0)) * vehicles.KEY_SPAN
    pos = np.searchsorted(self.key, base + s_from, side="right")
    if len(self.key) == 0:
      return np.full(np.shape(lane), -1)
    pos_c = np.minimum(pos, len(self.key) - 1)
    hit = (
        (pos < len(self.key))
        & (self.key.take(pos_c) < base + vehicles.KEY_SPAN)
        & (lane >= 0)
    )
    return np.where(hit, self.order.take(pos_c), -1)

  def last_before(self, scene, lane, s_to) -> np.ndarray:
    """Index of the last vehicle on `lane` with s < s_to, -1 if none. (n,)"""
    base = (scene * self.num_lanes + np.maximum(lane, 0)) * vehicles.KEY_SPAN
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
    found = self._head.take(
        np.asarray(scene) * self.num_lanes + np.maximum(lane, 0)
    )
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
      run_ends = np.append(vehicles.nonzero_indices(new_run)[1:], n)
      pos = run_ends.take(np.cumsum(new_run).take(rank) - 1)
    pos_c = np.minimum(pos, n - 1)
    hit = (pos < n) & (
        self.key.take(pos_c)
        < self._group * vehicles.KEY_SPAN + vehicles.KEY_SPAN
    )
    return np.where(hit, self.order.take(pos_c), -1)


def route_offsets(
    veh: vehicles.Vehicles, network: net_lib.LaneNetwork
) -> np.ndarray:
  """(N, ROUTE) path distance from the vehicle centre to each route lane's start."""
  lengths = network.length.take(veh.route)
  # Running sums column by column (numpy is slow along a short last axis).
  offsets = np.empty(lengths.shape)
  offsets[:, 0] = 0.0
  start = offsets[:, 0]
  for k in range(1, vehicles.ROUTE):
    offsets[:, k] = start = start + lengths[:, k - 1]
  return offsets - veh.s[:, None]


def find_leaders(
    veh: vehicles.Vehicles,
    context: vehicles.TrafficContext,
    positions: LanePositions,
    offsets: np.ndarray,
):
  """Nearest vehicle ahead along each route: (gap [m], its speed, its index).

  Gaps are bumper to bumper along the path; inf / -1 where none within reach.
  Vehicles on a sibling connector (same lane of origin) count until their rear
  has cleared the stretch where the two paths overlap.
  """
  network = context.network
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
  gap = np.where(
      candidate >= 0, -veh.s + veh.s.take(c) - half.take(c) - half, np.inf
  )
  leader = np.where(candidate >= 0, candidate, -1)
  # Without a leader on its own lane, the leader is the first vehicle on the
  # nearest next lane that has one (within reach): the later lanes are farther.
  rows = vehicles.nonzero_indices(
      np.isinf(gap) & (offsets[:, 1] < vehicles.LOOKAHEAD_M)
  )
  if len(rows):
    heads = positions.first_on_lane(
        scene.take(rows)[:, None], veh.route[rows, 1:]
    )
    reach = offsets[rows, 1:]
    candidate = np.full(len(rows), -1)
    path_offset = np.zeros(len(rows))
    for k in range(
        vehicles.ROUTE - 2, -1, -1
    ):  # the nearest lane is written last
      found = (heads[:, k] >= 0) & (reach[:, k] < vehicles.LOOKAHEAD_M)
      candidate = np.where(found, heads[:, k], candidate)
      path_offset = np.where(found, reach[:, k], path_offset)
    consider(rows, candidate, path_offset)
  lane_kind = network.kind.take(veh.route[:, :2])
  for k_route in (0, 1):
    rows = vehicles.nonzero_indices(
        (lane_kind[:, k_route] == cm.CONNECTOR) & (offsets[:, k_route] < 30.0)
    )
    if len(rows) == 0:
      continue
    lane = veh.route[rows, k_route]
    siblings = network.siblings.take(lane, axis=0)  # (r, MAX_SIBLINGS)
    row_scene = scene.take(rows)[:, None]
    if k_route == 0:
      candidates = positions.first_after(
          row_scene, siblings, veh.s.take(rows)[:, None]
      )
    else:
      candidates = positions.first_on_lane(row_scene, siblings)
    overlapping = rear.take(
        np.maximum(candidates, 0)
    ) < network.sibling_clear_s.take(lane, axis=0)
    path_offset = offsets[rows, k_route]
    for k_sib in range(siblings.shape[1]):
      consider(rows, candidates[:, k_sib], path_offset, overlapping[:, k_sib])
  if context.lane_changes is not None:
    _keep_clear_of_the_lane_left(
        veh, context.lane_changes.origin, positions, consider
    )
  speed = np.where(leader >= 0, veh.v.take(np.maximum(leader, 0)), 0.0)
  return gap, speed, leader


def _keep_clear_of_the_lane_left(
    veh: vehicles.Vehicles,
    origin: np.ndarray,
    positions: LanePositions,
    consider,
) -> None:
  """While an ego changes lanes (its route is already on the new lane) it is
  on both: it also keeps behind the vehicle ahead on the lane it leaves, and
  the vehicle behind it there keeps behind it.

  origin: (S,) the lane each scene's ego (row = scene) is leaving, -1 if none.
  consider: `find_leaders`' update of (gap, leader) for rows and candidates.
  """
  egos = vehicles.nonzero_indices(origin >= 0)
  if len(egos) == 0:
    return
  lane, s = origin.take(egos), veh.s.take(egos)
  ahead = positions.first_after(egos, lane, s)
  consider(egos, ahead, -s)
  behind = positions.last_before(egos, lane, s)
  has = behind >= 0
  followers = behind[has]
  consider(followers, egos[has], -veh.s.take(followers))
