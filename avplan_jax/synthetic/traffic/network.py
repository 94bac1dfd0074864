"""The lane graph of a `CityMap` as padded arrays, for vectorised driving.

Vehicles move along lanes in lane coordinates (lane index, arc length s of the
vehicle centre, lateral offset). This module resamples every lane centreline, and
precomputes what the simulator asks about junctions: which connectors conflict
(their swept paths come close, or they merge into the same lane), which connector
must give way to which (priority), which connectors leave the same lane (siblings,
until their paths separate), and where a connector crosses a crosswalk.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax import host_geometry
from avplan_jax.synthetic.city import city_map as cm

MAX_SUCCESSORS = 3
MAX_PREDECESSORS = 8
MAX_SIBLINGS = 2
MAX_CROSSINGS = 2
# Vehicle sizes the junction geometry is checked for (`_junction_rules`).
_NORMAL_HALF_WIDTH, _NORMAL_LENGTH = 1.05, 6.2  # up to a van
_LONG_HALF_WIDTH, _LONG_LENGTH = 1.28, 12.5  # up to a bus
_SWEPT_MARGIN = 0.5  # [m]
LATERAL_ACCELERATION = 2.5  # comfortable, sets connector speed limits [m/s^2]
MIN_TURN_SPEED = 3.0  # [m/s]
_SPACING_M = 1.0


@dataclasses.dataclass
class LaneNetwork:
  """Lanes as arrays. NL lanes, P centreline points, NC crosswalks.

  Attributes:
    centre: (NL, P, 2) centreline points, evenly spaced along each lane [m].
    heading: (NL, P) centreline heading, unwrapped along the lane [rad].
    num_points: (NL,) valid points of each lane (>= 2).
    spacing: (NL,) distance between consecutive points [m].
    length: (NL,) [m].
    successors: (NL, MAX_SUCCESSORS) int lane indices, -1 padding.
    successor_cum_weight: (NL, MAX_SUCCESSORS) cumulative choice probability.
    predecessors: (NL, MAX_PREDECESSORS) int, -1 padding.
    speed_limit: (NL,) [m/s] (connectors limited by curvature).
    kind, junction, light, stop_sign, width, movement, major, parking,
      outermost: per-lane copies of the `CityMap` fields.
    conflict: (NL, NL) bool connector pairs that must not be occupied together.
    conflict_long: (NL, NL) bool the same when a long vehicle is one of them.
    yields: (NL, NL) bool yields[a, b]: a vehicle entering a must give way to
      vehicles approaching b.
    conflict_list, conflict_long_list, yields_list: (NL, K) the same as padded
      lists of lane indices (-1 padding), for fast gathers.
    priority_rank: (NL,) int, higher goes first when two requests meet.
    siblings: (NL, MAX_SIBLINGS) int other connectors leaving the same lane.
    sibling_clear_s: (NL, MAX_SIBLINGS) s along the sibling beyond which its
      vehicles no longer overlap this connector [m].
    crossing_crosswalk: (NL, MAX_CROSSINGS) int crosswalks a connector crosses.
    crossing_s_in, crossing_s_out: (NL, MAX_CROSSINGS) s range of the crossing.
    crossing_u: (NL, MAX_CROSSINGS) where along the pedestrian crossing edge
      (from its start node) the lane crosses [m].
    crosswalk_edge: (NC,) pedestrian edge of each crosswalk.
    left_neighbour, right_neighbour: (NL,) int32 the street lane beside a
      street lane in the same direction (same ends, so the same arc lengths
      side by side), -1 if none (and for connectors).
  """

  centre: np.ndarray
  heading: np.ndarray
  num_points: np.ndarray
  spacing: np.ndarray
  length: np.ndarray
  successors: np.ndarray
  successor_cum_weight: np.ndarray
  predecessors: np.ndarray
  speed_limit: np.ndarray
  kind: np.ndarray
  junction: np.ndarray
  light: np.ndarray
  stop_sign: np.ndarray
  width: np.ndarray
  movement: np.ndarray
  major: np.ndarray
  parking: np.ndarray
  outermost: np.ndarray
  conflict: np.ndarray
  conflict_long: np.ndarray
  yields: np.ndarray
  conflict_list: np.ndarray
  conflict_long_list: np.ndarray
  yields_list: np.ndarray
  priority_rank: np.ndarray
  siblings: np.ndarray
  sibling_clear_s: np.ndarray
  crossing_crosswalk: np.ndarray
  crossing_s_in: np.ndarray
  crossing_s_out: np.ndarray
  crossing_u: np.ndarray
  crosswalk_edge: np.ndarray
  left_neighbour: np.ndarray
  right_neighbour: np.ndarray

  @property
  def num_lanes(self) -> int:
    return len(self.length)


def _as_lists(matrix: np.ndarray) -> np.ndarray:
  """(n, n) bool -> (n, K) column indices of the true entries, -1 padding."""
  width = max(1, int(matrix.sum(axis=1).max()))
  lists = np.full((len(matrix), width), -1, np.int32)
  rows, cols = np.nonzero(matrix)
  place = np.arange(len(rows)) - np.searchsorted(rows, rows)
  lists[rows, place] = cols
  return lists


def _resample(centre: np.ndarray) -> tuple[np.ndarray, float]:
  """(n, 2) polyline -> (m, 2) evenly spaced points and their spacing."""
  seg = host_geometry.length_np(np.diff(centre, axis=0))
  arc = np.concatenate([[0.0], np.cumsum(seg)])
  num = max(2, int(np.ceil(arc[-1] / _SPACING_M)) + 1)
  targets = np.linspace(0.0, arc[-1], num)
  points = np.stack(
      [np.interp(targets, arc, centre[:, i]) for i in range(2)], -1
  )
  return points, arc[-1] / (num - 1)


def _headings(points: np.ndarray) -> np.ndarray:
  tangent = np.gradient(points, axis=0)
  return np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))


def _min_distance(a: np.ndarray, b: np.ndarray) -> float:
  return float(host_geometry.length_np(a[:, None] - b[None]).min())


def _box_gap(low_a, high_a, low_b, high_b) -> float:
  """Distance between two boxes (2,) corners: a lower bound on the distance
  between any points inside them (so exact distances can be skipped when even
  the bound is too large)."""
  gap = np.maximum(np.maximum(low_a - high_b, low_b - high_a), 0.0)
  return float(np.hypot(gap[0], gap[1]))


def _inside_convex(
    points: np.ndarray, polygon: np.ndarray, margin: float
) -> np.ndarray:
  """(n,) bool points within `margin` of the inside of a convex polygon (k, 2)."""
  edges = np.roll(polygon, -1, axis=0) - polygon
  normals = np.stack([edges[:, 1], -edges[:, 0]], -1)
  normals /= host_geometry.length_np(normals)[:, None]
  # Orient normals outward (the polygon may be clockwise or counter-clockwise).
  centre = polygon.mean(axis=0)
  outward = np.sign(np.einsum("kd,kd->k", normals, polygon - centre))
  normals *= outward[:, None]
  signed = np.einsum("nkd,kd->nk", points[:, None] - polygon[None], normals)
  return (signed <= margin).all(axis=1)


def build_network(city: cm.CityMap) -> LaneNetwork:
  """Compiles `city` into a `LaneNetwork` (one-off, a few seconds)."""
  lanes = city.road_map.lanes
  index = {lane.id: i for i, lane in enumerate(lanes)}
  num = len(lanes)
  resampled = [_resample(0.5 * (lane.left + lane.right)) for lane in lanes]
  points = max(len(p) for p, _ in resampled)
  centre = np.zeros((num, points, 2))
  heading = np.zeros((num, points))
  num_points = np.zeros(num, np.int32)
  spacing = np.zeros(num)
  for i, (p, step) in enumerate(resampled):
    centre[i, : len(p)], centre[i, len(p) :] = p, p[-1]
    h = _headings(p)
    heading[i, : len(p)], heading[i, len(p) :] = h, h[-1]
    num_points[i], spacing[i] = len(p), step
  length = spacing * (num_points - 1)

  successors = np.full((num, MAX_SUCCESSORS), -1, np.int32)
  weights = np.zeros((num, MAX_SUCCESSORS))
  predecessors = np.full((num, MAX_PREDECESSORS), -1, np.int32)
  pred_count = np.zeros(num, int)
  for i, lane in enumerate(lanes):
    for k, succ in enumerate(lane.successors):
      j = index[succ]
      successors[i, k] = j
      movement = int(city.lane_movement[j])
      weights[i, k] = cm.MOVEMENT_WEIGHT.get(movement, 1.0)
      predecessors[j, pred_count[j]] = i
      pred_count[j] += 1
  cum_weight = np.cumsum(weights, axis=1) / np.maximum(
      weights.sum(axis=1, keepdims=True), 1e-9
  )
  cum_weight[successors < 0] = 2.0  # never chosen

  speed_limit = city.lane_speed_limit.copy()
  connectors = np.flatnonzero(city.lane_kind == cm.CONNECTOR)
  for i in connectors:
    bend = np.abs(np.diff(heading[i, : num_points[i]])).max() / spacing[i]
    speed_limit[i] = min(
        speed_limit[i],
        max(MIN_TURN_SPEED, np.sqrt(LATERAL_ACCELERATION / max(bend, 1e-6))),
    )

  curvature = np.zeros(num)
  for i in connectors:
    curvature[i] = (
        np.abs(np.diff(heading[i, : num_points[i]])).max() / spacing[i]
    )
  conflict, conflict_long, yields, rank = _junction_rules(
      city, connectors, centre, num_points, predecessors, curvature
  )
  siblings, clear_s = _siblings(
      connectors, centre, num_points, spacing, predecessors, curvature
  )
  crossings = _crossings(city, connectors, centre, num_points, spacing)
  crosswalk_edge = np.full(len(city.road_map.crosswalks), -1, np.int32)
  neighbour = lambda name: np.array(
      [index.get(getattr(lane, name), -1) for lane in lanes], np.int32
  )
  for e, c in enumerate(city.ped_edge_crosswalk):
    if c >= 0:
      crosswalk_edge[c] = e
  return LaneNetwork(
      centre=centre,
      heading=heading,
      num_points=num_points,
      spacing=spacing,
      length=length,
      successors=successors,
      successor_cum_weight=cum_weight,
      predecessors=predecessors,
      speed_limit=speed_limit,
      kind=city.lane_kind,
      junction=city.lane_junction,
      light=city.lane_light,
      stop_sign=city.lane_stop_sign,
      width=city.lane_width,
      movement=city.lane_movement,
      major=city.lane_major,
      parking=city.lane_parking,
      outermost=city.lane_outermost,
      conflict=conflict,
      conflict_long=conflict_long,
      yields=yields,
      conflict_list=_as_lists(conflict),
      conflict_long_list=_as_lists(conflict_long),
      yields_list=_as_lists(yields),
      priority_rank=rank,
      siblings=siblings,
      sibling_clear_s=clear_s,
      crossing_crosswalk=crossings[0],
      crossing_s_in=crossings[1],
      crossing_s_out=crossings[2],
      crossing_u=crossings[3],
      crosswalk_edge=crosswalk_edge,
      left_neighbour=neighbour("left_neighbour"),
      right_neighbour=neighbour("right_neighbour"),
  )


def _sweep(length: float, curvature: float) -> float:
  """How far a rigid box of `length` on an arc sticks out of it sideways [m].

  The box is tangent to the arc at its centre, so its ends lie off the arc by
  the sagitta R - sqrt(R^2 - (L/2)^2) (R = 1 / curvature).
  """
  half = 0.5 * length
  if curvature <= 1e-6:
    return 0.0
  radius = 1.0 / curvature
  return radius - np.sqrt(radius**2 - half**2) if half < radius else half


def _lane_boxes(centre: np.ndarray, num_points: np.ndarray):
  """Bounding boxes (NL, 2) low and high corners of the lane centrelines."""
  valid = np.arange(centre.shape[1])[None, :, None] < num_points[:, None, None]
  return (
      np.where(valid, centre, np.inf).min(axis=1),
      np.where(valid, centre, -np.inf).max(axis=1),
  )


def lane_boxes(network: LaneNetwork) -> tuple[np.ndarray, np.ndarray]:
  """Bounding boxes (NL, 2) low and high corners of the lane centrelines."""
  return _lane_boxes(network.centre, network.num_points)


def _junction_rules(
    city, connectors, centre, num_points, predecessors, curvature
):
  """Conflict and give-way matrices between the connectors of each junction.

  Two connectors conflict when vehicles on them could touch: their centrelines
  come closer than the vehicles' half widths plus how far their ends sweep out
  on the curves (plus a margin), or they merge into the same lane. `conflict`
  holds for ordinary vehicles (up to a van), `conflict_long` when a long vehicle
  (bus, truck) is involved. Connectors leaving the same lane never conflict
  (their vehicles follow one another, see `_siblings`).

  Rank: major approach over minor, and within that through/right over left; a
  connector yields to conflicting ones of higher rank, except that at a signalised
  junction only the same axis (both green together) is considered.
  """
  num = len(num_points)
  conflict = np.zeros((num, num), bool)
  conflict_long = np.zeros((num, num), bool)
  yields = np.zeros((num, num), bool)
  rank = np.zeros(num, np.int32)
  rank[connectors] = 2 * city.lane_major[connectors] + (
      city.lane_movement[connectors] != cm.LEFT
  )
  by_junction = {}
  for i in connectors:
    by_junction.setdefault(int(city.lane_junction[i]), []).append(i)
  low, high = _lane_boxes(centre, num_points)
  for junction, members in by_junction.items():
    signalised = bool(city.junction_signalised[junction])
    for a_pos, a in enumerate(members):
      for b in members[a_pos + 1 :]:
        if predecessors[a, 0] == predecessors[b, 0]:
          continue
        merge = (
            city.road_map.lanes[a].successors
            == city.road_map.lanes[b].successors
        )
        normal = (
            2 * _NORMAL_HALF_WIDTH
            + _SWEPT_MARGIN
            + _sweep(_NORMAL_LENGTH, curvature[a])
            + _sweep(_NORMAL_LENGTH, curvature[b])
        )
        long = (
            2 * _LONG_HALF_WIDTH
            + _SWEPT_MARGIN
            + _sweep(_LONG_LENGTH, curvature[a])
            + _sweep(_LONG_LENGTH, curvature[b])
        )
        # Paths farther apart than `long` (>= `normal`) decide nothing here.
        distance = (
            np.inf
            if _box_gap(low[a], high[a], low[b], high[b]) > long
            else _min_distance(
                centre[a, : num_points[a]], centre[b, : num_points[b]]
            )
        )
        if merge or distance < long:
          conflict_long[a, b] = conflict_long[b, a] = True
        if not (merge or distance < normal):
          continue
        conflict[a, b] = conflict[b, a] = True
        if signalised and city.lane_axis[a] != city.lane_axis[b]:
          continue
        if rank[a] < rank[b]:
          yields[a, b] = True
        elif rank[b] < rank[a]:
          yields[b, a] = True
  return conflict, conflict_long, yields, rank


def _siblings(connectors, centre, num_points, spacing, predecessors, curvature):
  """Connectors leaving the same lane, and where each stops overlapping the other.

  A vehicle on a sibling is treated as a leader until its rear passes the point
  beyond which the two paths are apart by more than two long vehicles need.
  """
  num = len(num_points)
  siblings = np.full((num, MAX_SIBLINGS), -1, np.int32)
  clear_s = np.zeros((num, MAX_SIBLINGS))
  by_source = {}
  for i in connectors:
    by_source.setdefault(int(predecessors[i, 0]), []).append(i)
  for members in by_source.values():
    for a in members:
      others = [b for b in members if b != a][:MAX_SIBLINGS]
      for k, b in enumerate(others):
        pa, pb = centre[a, : num_points[a]], centre[b, : num_points[b]]
        distance = host_geometry.length_np(pb[:, None] - pa[None]).min(axis=1)
        needed = (
            2 * _LONG_HALF_WIDTH
            + _SWEPT_MARGIN
            + _sweep(_LONG_LENGTH, curvature[a])
            + _sweep(_LONG_LENGTH, curvature[b])
        )
        apart = np.flatnonzero(distance > needed)
        first = apart[0] if len(apart) else num_points[b] - 1
        siblings[a, k] = b
        clear_s[a, k] = first * spacing[b]
  return siblings, clear_s


def _crossings(city, connectors, centre, num_points, spacing):
  num = len(num_points)
  cw = np.full((num, MAX_CROSSINGS), -1, np.int32)
  s_in = np.zeros((num, MAX_CROSSINGS))
  s_out = np.zeros((num, MAX_CROSSINGS))
  u = np.zeros((num, MAX_CROSSINGS))
  crosswalk_edge = {
      int(c): e for e, c in enumerate(city.ped_edge_crosswalk) if c >= 0
  }
  by_junction = {}
  for c, junction in enumerate(city.crosswalk_junction):
    by_junction.setdefault(int(junction), []).append(c)
  low, high = _lane_boxes(centre, num_points)
  polygons = [np.asarray(c.polygon) for c in city.road_map.crosswalks]
  for i in connectors:
    pts = centre[i, : num_points[i]]
    slot = 0
    for c in by_junction.get(int(city.lane_junction[i]), []):
      # Points within 0.3 m of a crosswalk (a rectangle) lie within 0.3 * sqrt(2)
      # of its box: a lane whose box is farther crosses nothing.
      polygon = polygons[c]
      if (
          _box_gap(low[i], high[i], polygon.min(axis=0), polygon.max(axis=0))
          > 1.0
      ):
        continue
      inside = np.flatnonzero(_inside_convex(pts, polygon, margin=0.3))
      if len(inside) == 0 or slot >= MAX_CROSSINGS:
        continue
      edge = city.ped_edge_points[crosswalk_edge[c]]
      direction = (edge[2] - edge[0]) / np.linalg.norm(edge[2] - edge[0])
      middle = pts[inside].mean(axis=0)
      cw[i, slot] = c
      s_in[i, slot] = inside[0] * spacing[i]
      s_out[i, slot] = inside[-1] * spacing[i]
      u[i, slot] = float((middle - edge[0]) @ direction)
      slot += 1
  return cw, s_in, s_out, u


def lane_pose(
    network: LaneNetwork, lane: np.ndarray, s: np.ndarray, lateral: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
  """World pose of points in lane coordinates.

  Args:
    network: the lanes.
    lane, s, lateral: (...) lane index, arc length [m] and offset to the left of
      the centreline [m].

  Returns:
    xy (..., 2) [m] and heading (...) [rad].
  """
  lane = np.maximum(lane, 0)
  position = s / network.spacing.take(lane)
  # np.minimum / np.maximum rather than np.clip: the same values, less overhead.
  i0 = np.minimum(
      np.maximum(np.floor(position).astype(np.int64), 0),
      network.num_points.take(lane) - 2,
  )
  frac = np.minimum(np.maximum(position - i0, 0.0), 1.0)
  # Gathers from the flattened tables: far faster than (lane, i0) indexing.
  point = lane * network.centre.shape[1] + i0
  centre = network.centre.reshape(-1, 2)
  p0 = centre.take(point, axis=0)
  p1 = centre.take(point + 1, axis=0)
  heading_table = network.heading.reshape(-1)
  heading = (1.0 - frac) * heading_table.take(
      point
  ) + frac * heading_table.take(point + 1)
  xy = p0 + (p1 - p0) * frac[..., None]
  # Moved along the normal (-sin, cos) coordinate by coordinate: no normal
  # array, and x - sin * lateral is bit for bit x + (-sin) * lateral.
  xy[..., 0] -= np.sin(heading) * lateral
  xy[..., 1] += np.cos(heading) * lateral
  return xy, heading
