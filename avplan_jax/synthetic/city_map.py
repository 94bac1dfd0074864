"""Procedural city maps: a perturbed grid of two-way streets and their junctions.

A map is a grid of junction nodes (block lengths drawn per row and column, nodes
jittered by a few metres, a few interior street segments removed so that some
junctions become T-junctions) joined by straight two-way streets with 1-3 lanes per
direction, right-hand traffic. Each street (a grid row or column) keeps its lane
count, lane width, speed limit and kerb-side parking along its length.

Lanes. A street segment carries one `Lane` per direction and lane, from the stop
line at one junction to the start of the junction area at the next. Junctions are
crossed on *connector* lanes (one per allowed movement of an incoming lane: through,
left, right), which join the end of an incoming lane to the start of an outgoing
one. Lane use per approach with n lanes: n = 1 all movements; n = 2 inner lane left
+ through, outer lane through + right; n = 3 inner lane left only (a turn lane),
middle through, outer through + right (T-junctions fall back to what exists).

Stop lines. A stop line is where a controlled incoming lane ends before its
junction: vehicles waiting for a light or a stop sign hold their front bumper just
before the end of that lane. Signalised approaches carry `light_ids`. Unsignalised
junctions are either two-way stops (the minor approaches have a stop sign and
give way to the major road) or, for some four-arm junctions, all-way stops
(every approach has a stop sign; first come, first served), both recorded in
`CityMap.lane_stop_sign`; two-arm bends are uncontrolled.

Lights. Each approach of a signalised junction has one light with three faces (red,
yellow, green) controlling all its incoming lanes. A junction's plan has two axes
(pairs of opposite approaches): axis 0 green, yellow, all-red, axis 1 green,
yellow, all-red; it repeats with a per-junction offset (`signals.py`).

Pedestrians. Sidewalks are implicit: a band beyond each kerb (kerb = outermost lane
boundary plus the parking strip, if any). The pedestrian network (`CityMap.ped_*`)
has a node at each end of each junction arm's crossing line, sidewalk edges along
the blocks, short corner edges and crosswalk edges across arms with a crosswalk.

Buildings. Each block between four streets is filled by one building whose walls
stand `BUILDING_SETBACK_M` behind the sidewalks (a street removed from the grid
leaves two blocks whose buildings meet at its centre line). They carry no
semantics for the planner; perception uses them to decide what the AV can see.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.data import road_map as rm

SEGMENT, CONNECTOR = 0, 1
THROUGH, LEFT, RIGHT = 0, 1, 2
RED, YELLOW, GREEN = 0, 1, 2  # index into road_map.LIGHT_COLOURS

PARKING_STRIP_M = 2.4  # kerb-side parking lane width (outside the driving lanes)
SHOULDER_M = 0.4  # kerb offset beyond the outermost lane without parking
SIDEWALK_M = 3.5
BUILDING_SETBACK_M = 1.0  # from the sidewalk's outer edge to the building wall
CROSSWALK_WIDTH_M = 3.0
STOP_LINE_GAP_M = 1.0  # from the stop line to the near edge of the crosswalk
_CROSSWALK_KERB_GAP_M = 0.5  # from the crossing street's kerb to the crosswalk
_SKEW_MARGIN_M = 1.0  # junction setback margin for non-orthogonal arms

# Lane use of each lane of an approach, by lane count (inner lane first).
_LANE_USE = {
    1: ((THROUGH, LEFT, RIGHT),),
    2: ((LEFT, THROUGH), (THROUGH, RIGHT)),
    3: ((LEFT,), (THROUGH,), (THROUGH, RIGHT)),
}
MOVEMENT_WEIGHT = {THROUGH: 0.6, LEFT: 0.2, RIGHT: 0.2}


@dataclasses.dataclass(frozen=True)
class MapParams:
  """Size and variety of a generated city."""

  columns: int = 9  # junction nodes along x
  rows: int = 9  # junction nodes along y
  block_min_m: float = 85.0
  block_max_m: float = 150.0
  node_jitter_m: float = 4.0
  removed_segment_fraction: float = 0.08
  # Which junctions have lights follows the street hierarchy, as in a real
  # city: where two main roads (2+ lanes per direction) cross mostly; a
  # side street (1 lane) joining a main road mostly gets a stop sign (the main
  # road flows freely); two side streets rarely have lights. Chances for four
  # arms (half of them for three).
  signalised_fraction: float = 0.6  # main road x main road
  signalised_side_street_fraction: float = 0.15  # main road x side street
  signalised_residential_fraction: float = 0.1  # side street x side street
  # Of unsignalised four-arm junctions of two side streets (a main road never
  # has to stop at an unsignalised junction).
  all_way_stop_fraction: float = 0.5
  unsignalised_crosswalk_fraction: float = 0.35  # per arm
  signal_cycle_s: tuple = (60.0, 80.0)  # the city's common cycle, drawn once
  # Share of the green time given to the axis with more lanes.
  major_green_share: tuple = (0.55, 0.65)
  side_street_major_green_share: tuple = (0.7, 0.8)  # main road x side street
  # Lights along a major road turn green one after another for traffic at this
  # speed (a "green wave" in the direction of increasing x or y) [m/s].
  progression_speed_mps: float = 11.0


@dataclasses.dataclass
class CityMap:
  """A generated city: the `RoadMap` plus what the simulator needs to drive it.

  Lane-indexed arrays follow `road_map.lanes` (NL lanes); light-indexed ones
  follow `road_map.lights` (NT lights); crosswalk-indexed ones follow
  `road_map.crosswalks` (NC); junction-indexed ones have NJ entries.

  Attributes:
    road_map: lanes, crosswalks and lights as written to `road_map.json`.
    lane_kind: (NL,) int SEGMENT or CONNECTOR.
    lane_junction: (NL,) int junction an incoming segment lane ends at, or the
      junction a connector crosses.
    lane_arm: (NL,) int arm (of lane_junction) an incoming lane arrives on / a
      connector leaves from.
    lane_width: (NL,) lane width [m].
    lane_speed_limit: (NL,) [m/s] (street limit; connectors: limited by curvature
      in `network.py`).
    lane_light: (NL,) int light controlling an incoming lane, -1 if none.
    lane_stop_sign: (NL,) bool incoming lane of a minor approach (stop sign).
    lane_movement: (NL,) int THROUGH/LEFT/RIGHT for connectors, -1 for segments.
    lane_major: (NL,) bool connector leaves a major (priority) approach.
    lane_axis: (NL,) int signal axis (0/1) of a connector's approach.
    lane_parking: (NL,) bool a parking strip lies right of this outermost lane.
    lane_outermost: (NL,) bool the segment lane next to the kerb.
    junction_position: (NJ, 2) world [m].
    junction_signalised: (NJ,) bool.
    junction_plan: (NJ, 4) [green axis 0, green axis 1, yellow, all-red] [s].
    junction_offset: (NJ,) signal cycle offset [s].
    light_junction, light_axis: (NT,) int.
    light_position: (NT, 2) stop-line centre of the light's approach [m].
    light_faces: (NT, 3) face ids of the red, yellow and green faces.
    crosswalk_junction: (NC,) int.
    crosswalk_walk_axis: (NC,) int signal axis whose green lets pedestrians
      cross (the axis parallel to the walk), -1 at unsignalised junctions.
    ped_nodes: (NN, 2) pedestrian network nodes [m].
    ped_edges: (NE, 2) int node indices (start, end).
    ped_edge_points: (NE, 3, 2) edge polyline start, middle, end [m].
    ped_edge_crosswalk: (NE,) int crosswalk index of a crossing edge, else -1.
    building_corners: (NB, 4, 2) footprints of the buildings, one per block,
      counter-clockwise, convex [m].
  """

  road_map: rm.RoadMap
  lane_kind: np.ndarray
  lane_junction: np.ndarray
  lane_arm: np.ndarray
  lane_width: np.ndarray
  lane_speed_limit: np.ndarray
  lane_light: np.ndarray
  lane_stop_sign: np.ndarray
  lane_movement: np.ndarray
  lane_major: np.ndarray
  lane_axis: np.ndarray
  lane_parking: np.ndarray
  lane_outermost: np.ndarray
  junction_position: np.ndarray
  junction_signalised: np.ndarray
  junction_plan: np.ndarray
  junction_offset: np.ndarray
  light_junction: np.ndarray
  light_axis: np.ndarray
  light_position: np.ndarray
  light_faces: list
  crosswalk_junction: np.ndarray
  crosswalk_walk_axis: np.ndarray
  ped_nodes: np.ndarray
  ped_edges: np.ndarray
  ped_edge_points: np.ndarray
  ped_edge_crosswalk: np.ndarray
  building_corners: np.ndarray


# ------------------------------------------------------------------- the grid


@dataclasses.dataclass
class _Street:
  lanes: int
  lane_width: float
  speed_limit: float
  parking: tuple  # (right of forward direction, right of backward direction)


@dataclasses.dataclass
class _Segment:
  node_a: int
  node_b: int
  street: _Street

  def kerb(self, forward: bool) -> float:
    """Distance from the centre line to the kerb right of a direction [m]."""
    park = self.street.parking[0 if forward else 1]
    return self.street.lanes * self.street.lane_width + (
        PARKING_STRIP_M if park else SHOULDER_M)


@dataclasses.dataclass
class _Arm:
  segment: int
  outward: np.ndarray  # (2,) unit direction from the node along the segment
  forward: bool  # the segment runs node_a -> node_b away from this node
  axis: int = 0
  setback: float = 0.0  # node -> stop line / lane start distance [m]
  crosswalk: int = -1


def _street(rng: np.random.Generator) -> _Street:
  lanes = int(rng.choice([1, 2, 3], p=[0.35, 0.45, 0.2]))
  limit_mph = {1: [25, 30], 2: [25, 30, 35], 3: [30, 35]}[lanes]
  return _Street(lanes=lanes, lane_width=float(rng.uniform(3.1, 3.6)),
                 speed_limit=float(rng.choice(limit_mph)) * 0.44704,
                 parking=(bool(rng.random() < 0.6), bool(rng.random() < 0.6)))


def _grid(rng: np.random.Generator, params: MapParams):
  """Nodes (N, 2), segments and the per-node list of incident segment ids."""
  xs = np.concatenate([[0.0], np.cumsum(rng.uniform(
      params.block_min_m, params.block_max_m, params.columns - 1))])
  ys = np.concatenate([[0.0], np.cumsum(rng.uniform(
      params.block_min_m, params.block_max_m, params.rows - 1))])
  gx, gy = np.meshgrid(xs, ys, indexing="ij")
  nodes = np.stack([gx.ravel(), gy.ravel()], -1)
  nodes += rng.uniform(-params.node_jitter_m, params.node_jitter_m, nodes.shape)
  node = lambda i, j: i * params.rows + j
  row_streets = [_street(rng) for _ in range(params.rows)]
  col_streets = [_street(rng) for _ in range(params.columns)]
  segments = []
  for i in range(params.columns):
    for j in range(params.rows):
      if i + 1 < params.columns:
        segments.append(_Segment(node(i, j), node(i + 1, j), row_streets[j]))
      if j + 1 < params.rows:
        segments.append(_Segment(node(i, j), node(i, j + 1), col_streets[i]))
  segments = _remove_some(rng, segments, len(nodes),
                          params.removed_segment_fraction)
  return nodes, segments


def _connected(segments, num_nodes) -> bool:
  neighbours = [[] for _ in range(num_nodes)]
  for seg in segments:
    neighbours[seg.node_a].append(seg.node_b)
    neighbours[seg.node_b].append(seg.node_a)
  seen, todo = {0}, [0]
  while todo:
    for other in neighbours[todo.pop()]:
      if other not in seen:
        seen.add(other)
        todo.append(other)
  return len(seen) == num_nodes


def _remove_some(rng, segments, num_nodes, fraction):
  """Drops ~fraction of segments whose both ends keep >= 3 arms; stays connected."""
  degree = np.zeros(num_nodes, int)
  for seg in segments:
    degree[seg.node_a] += 1
    degree[seg.node_b] += 1
  kept = list(segments)
  for index in rng.permutation(len(segments))[:int(fraction * len(segments))]:
    seg = segments[index]
    if degree[seg.node_a] <= 3 or degree[seg.node_b] <= 3:
      continue
    trial = [s for s in kept if s is not seg]
    if _connected(trial, num_nodes):
      kept = trial
      degree[seg.node_a] -= 1
      degree[seg.node_b] -= 1
  return kept


def _unit(v: np.ndarray) -> np.ndarray:
  return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _left_normal(d: np.ndarray) -> np.ndarray:
  return np.stack([-d[..., 1], d[..., 0]], -1)


def _angle(v: np.ndarray) -> float:
  return float(np.arctan2(v[1], v[0]))


def _wrap(angle):
  return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _node_arms(nodes, segments):
  """Per node: its arms sorted counter-clockwise by outward direction."""
  arms = [[] for _ in range(len(nodes))]
  for index, seg in enumerate(segments):
    d = _unit(nodes[seg.node_b] - nodes[seg.node_a])
    arms[seg.node_a].append(_Arm(index, d, True))
    arms[seg.node_b].append(_Arm(index, -d, False))
  for node_arms in arms:
    node_arms.sort(key=lambda arm: _angle(arm.outward))
  return arms


def _arm_kerbs(arm: _Arm, seg: _Segment) -> tuple[float, float]:
  """(left, right) kerb distances seen looking out along the arm [m]."""
  # Outward along a forward arm is the segment's forward direction, whose right
  # kerb is kerb(True); its left kerb is the backward direction's right kerb.
  if arm.forward:
    return seg.kerb(False), seg.kerb(True)
  return seg.kerb(True), seg.kerb(False)


def _assign_axes(node_arms) -> None:
  """Pairs the most opposite arms as axis 0; the others form axis 1."""
  count = len(node_arms)
  if count == 4:
    for k, arm in enumerate(node_arms):
      arm.axis = k % 2
    return
  best, pair = 1.0, None
  for a in range(count):
    for b in range(a + 1, count):
      dot = float(node_arms[a].outward @ node_arms[b].outward)
      if dot < best:
        best, pair = dot, (a, b)
  for k, arm in enumerate(node_arms):
    arm.axis = 0 if (pair is not None and best < -0.7 and k in pair) else 1
  if count == 2 and best >= -0.7:
    node_arms[0].axis = 0  # a bend: one arm per axis


def _movement(incoming: np.ndarray, outgoing: np.ndarray) -> int | None:
  """THROUGH/LEFT/RIGHT from heading into the node to heading out, None for U."""
  turn = _wrap(_angle(outgoing) - _angle(incoming))
  if abs(turn) < np.pi / 4:
    return THROUGH
  if np.pi / 4 <= turn < 3 * np.pi / 4:
    return LEFT
  if -3 * np.pi / 4 < turn <= -np.pi / 4:
    return RIGHT
  return None


def _lane_uses(lanes: int, available: set) -> list[list[int]]:
  """Movements of each lane of an approach, restricted to the available ones."""
  uses = []
  for k, designed in enumerate(_LANE_USE[lanes]):
    use = [m for m in designed if m in available]
    if not use:  # e.g. a through lane at a T-junction: turn to the nearer side
      prefer = (LEFT, RIGHT) if k < lanes / 2 else (RIGHT, LEFT)
      use = [next(m for m in prefer + (THROUGH,) if m in available)]
    uses.append(use)
  return uses


# --------------------------------------------------------------- the builder


def _bezier(p0, h0, p1, h1, num=16) -> np.ndarray:
  """(num, 2) cubic Bezier from p0 heading h0 to p1 heading h1."""
  reach = 0.42 * float(np.linalg.norm(p1 - p0))
  c0, c1 = p0 + h0 * reach, p1 - h1 * reach
  t = np.linspace(0.0, 1.0, num)[:, None]
  return ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * c0 + 3 * (1 - t) * t ** 2 * c1
          + t ** 3 * p1)


def _offset_polyline(centre: np.ndarray, offset: float) -> np.ndarray:
  """(n, 2) polyline shifted by `offset` to its left (negative: right)."""
  tangent = np.gradient(centre, axis=0)
  return centre + _left_normal(_unit(tangent)) * offset


class _Builder:
  """Accumulates lanes and their simulator metadata in index order."""

  def __init__(self):
    self.lanes: list[rm.Lane] = []
    self.meta: list[dict] = []

  def add(self, lane: rm.Lane, **meta) -> int:
    self.lanes.append(lane)
    self.meta.append(meta)
    return len(self.lanes) - 1

  def column(self, key, default, dtype):
    return np.array([m.get(key, default) for m in self.meta], dtype)


def _segment_lanes(builder, nodes, segments, arms_by_node, arm_of):
  """Adds every street lane; returns {(segment, forward): [lane index by k]}."""
  table = {}
  for index, seg in enumerate(segments):
    for forward in (True, False):
      start, end = ((seg.node_a, seg.node_b) if forward
                    else (seg.node_b, seg.node_a))
      d = _unit(nodes[end] - nodes[start])
      right = -_left_normal(d)
      p_start = nodes[start] + d * arm_of[(start, index)].setback
      p_end = nodes[end] - d * arm_of[(end, index)].setback
      width, n = seg.street.lane_width, seg.street.lanes
      ids = []
      for k in range(n):
        left_line = np.stack([p_start, p_end]) + right * (k * width)
        right_line = np.stack([p_start, p_end]) + right * ((k + 1) * width)
        lane = rm.Lane(id=f"s{index}{'f' if forward else 'b'}{k}",
                       left=left_line, right=right_line)
        ids.append(builder.add(
            lane, kind=SEGMENT, junction=end,
            arm=arms_by_node[end].index(arm_of[(end, index)]), width=width,
            limit=seg.street.speed_limit, outermost=(k == n - 1),
            parking=(k == n - 1 and seg.street.parking[0 if forward else 1])))
      for k, lane_index in enumerate(ids):
        lane = builder.lanes[lane_index]
        lane.left_neighbour = builder.lanes[ids[k - 1]].id if k > 0 else None
        lane.right_neighbour = (builder.lanes[ids[k + 1]].id if k + 1 < n
                                else None)
      table[(index, forward)] = ids
  return table


def _junction_connectors(builder, node, node_arms, segments, lane_table,
                         major_axis, light_of_arm):
  """Adds the connectors of one junction and links them as successors."""
  for a, arm_in in enumerate(node_arms):
    seg_in = segments[arm_in.segment]
    incoming = lane_table[(arm_in.segment, not arm_in.forward)]
    heading_in = -arm_in.outward
    targets = {}
    for b, arm_out in enumerate(node_arms):
      if b != a:
        movement = _movement(heading_in, arm_out.outward)
        if movement is not None and movement not in targets:
          targets[movement] = b
    uses = _lane_uses(seg_in.street.lanes, set(targets))
    left_rank = right_rank = 0
    for k, use in enumerate(uses):
      lane_in = builder.lanes[incoming[k]]
      successors = []
      for movement in use:
        b = targets[movement]
        outgoing = lane_table[(node_arms[b].segment, node_arms[b].forward)]
        if movement == THROUGH:
          k_out = min(k, len(outgoing) - 1)
        elif movement == LEFT:
          k_out = min(left_rank, len(outgoing) - 1)
        else:
          k_out = max(len(outgoing) - 1 - right_rank, 0)
        lane_out = builder.lanes[outgoing[k_out]]
        p0 = 0.5 * (lane_in.left[-1] + lane_in.right[-1])
        p1 = 0.5 * (lane_out.left[0] + lane_out.right[0])
        h0 = _unit(lane_in.left[-1] - lane_in.left[0])
        h1 = _unit(lane_out.left[-1] - lane_out.left[0])
        centre = _bezier(p0, h0, p1, h1)
        width = builder.meta[incoming[k]]["width"]
        connector = rm.Lane(
            id=f"j{node}a{a}k{k}b{b}o{k_out}",
            left=_offset_polyline(centre, 0.5 * width),
            right=_offset_polyline(centre, -0.5 * width),
            successors=(lane_out.id,))
        successors.append(builder.add(
            connector, kind=CONNECTOR, junction=node, arm=a, width=width,
            limit=builder.meta[outgoing[k_out]]["limit"], movement=movement,
            axis=arm_in.axis, major=(arm_in.axis == major_axis)))
      left_rank += LEFT in use
      right_rank += RIGHT in use
      lane_in.successors = tuple(builder.lanes[i].id for i in successors)
      meta = builder.meta[incoming[k]]
      meta["light"] = light_of_arm.get(a, -1)
      meta["stop_sign"] = (light_of_arm == {} and len(node_arms) >= 3
                           and (arm_in.axis != major_axis or major_axis < 0))
      if a in light_of_arm:
        lane_in.light_ids = (f"l{node}a{a}",)


def _setbacks(node_arms, segments) -> None:
  for arm in node_arms:
    others = [max(_arm_kerbs(o, segments[o.segment])) for o in node_arms
              if o is not arm]
    clear = max(others) if others else 0.0
    arm.setback = (clear + _CROSSWALK_KERB_GAP_M + CROSSWALK_WIDTH_M
                   + STOP_LINE_GAP_M + _SKEW_MARGIN_M)


def _crosswalk_polygon(node_xy, arm, seg) -> tuple[np.ndarray, float]:
  """(4, 2) crosswalk rectangle across an arm and its distance from the node."""
  near = arm.setback - STOP_LINE_GAP_M - CROSSWALK_WIDTH_M
  far = arm.setback - STOP_LINE_GAP_M
  left_kerb, right_kerb = _arm_kerbs(arm, seg)
  n = _left_normal(arm.outward)
  corners = [(near, -right_kerb), (far, -right_kerb), (far, left_kerb),
             (near, left_kerb)]
  polygon = np.array([node_xy + arm.outward * u + n * v for u, v in corners])
  return polygon, 0.5 * (near + far)


def _ped_node(node_xy, arm, seg, side: int, along: float) -> np.ndarray:
  """Sidewalk point at the crossing line of an arm, side +1 left / -1 right."""
  left_kerb, right_kerb = _arm_kerbs(arm, seg)
  kerb = left_kerb if side > 0 else right_kerb
  return (node_xy + arm.outward * along
          + _left_normal(arm.outward) * side * (kerb + 0.5 * SIDEWALK_M))


def _line_intersection(p, d, q, e) -> np.ndarray | None:
  matrix = np.stack([d, -e], -1)
  if abs(np.linalg.det(matrix)) < 1e-6:
    return None
  t = np.linalg.solve(matrix, q - p)
  return p + d * t[0]


class _PedGraph:
  def __init__(self):
    self.nodes, self.edges, self.points, self.crosswalk = [], [], [], []

  def node(self, xy) -> int:
    self.nodes.append(np.asarray(xy, float))
    return len(self.nodes) - 1

  def edge(self, a, b, via=None, crosswalk=-1):
    pa, pb = self.nodes[a], self.nodes[b]
    mid = 0.5 * (pa + pb) if via is None else via
    self.edges.append((a, b))
    self.points.append(np.stack([pa, mid, pb]))
    self.crosswalk.append(crosswalk)


def generate_city_map(seed: int, params: MapParams = MapParams()) -> CityMap:
  """A deterministic procedural city for `seed` (see the module docstring)."""
  rng = np.random.default_rng([seed, 0x6D6170])
  nodes, segments = _grid(rng, params)
  arms_by_node = _node_arms(nodes, segments)
  arm_of = {}
  for node, node_arms in enumerate(arms_by_node):
    _assign_axes(node_arms)
    _setbacks(node_arms, segments)
    for arm in node_arms:
      arm_of[(node, arm.segment)] = arm

  num_junctions = len(nodes)
  signalised = np.zeros(num_junctions, bool)
  major_axis = np.zeros(num_junctions, int)
  plan = np.zeros((num_junctions, 4))
  offset = np.zeros(num_junctions)
  # One cycle for the whole city, so that neighbouring lights can be coordinated.
  cycle = rng.uniform(*params.signal_cycle_s)
  for node, node_arms in enumerate(arms_by_node):
    arms = len(node_arms)
    lanes_by_axis = [sum(segments[a.segment].street.lanes for a in node_arms
                         if a.axis == axis) for axis in (0, 1)]
    # The major road: the one with the widest arm (a main road over a side
    # street), else the one with more lanes in all.
    widest = [max([segments[a.segment].street.lanes for a in node_arms
                   if a.axis == axis] or [0]) for axis in (0, 1)]
    main_roads = sum(lanes >= 2 for lanes in widest)
    chance = (params.signalised_residential_fraction,
              params.signalised_side_street_fraction,
              params.signalised_fraction)[main_roads]
    chance = {4: chance, 3: 0.5 * chance}.get(arms, 0.0)
    signalised[node] = rng.random() < chance
    major_axis[node] = int((widest[1], lanes_by_axis[1])
                           > (widest[0], lanes_by_axis[0]))
    if (not signalised[node] and arms == 4 and main_roads == 0
        and rng.random() < params.all_way_stop_fraction):
      major_axis[node] = -1  # all-way stop: no major road
    yellow, all_red = rng.uniform(3.5, 4.0), rng.uniform(1.5, 2.5)
    greens = cycle - 2.0 * (yellow + all_red)
    # The busier axis (more lanes) gets the larger share of the green; where
    # a side street crosses a main road, the main road most of it (as an
    # actuated signal gives the side street green only for its few cars).
    share = rng.uniform(*(
        params.side_street_major_green_share if main_roads == 1
        else params.major_green_share
        if (widest[0], lanes_by_axis[0]) != (widest[1], lanes_by_axis[1])
        else (0.5, 0.6)))
    major = max(int(major_axis[node]), 0)  # (-1: an all-way stop, no lights)
    green = np.zeros(2)
    green[major], green[1 - major] = share * greens, (1.0 - share) * greens
    plan[node] = (green[0], green[1], yellow, all_red)
    offset[node] = _progression_offset(nodes[node], node_arms, major,
                                       plan[node], cycle,
                                       params.progression_speed_mps)

  builder = _Builder()
  lane_table = _segment_lanes(builder, nodes, segments, arms_by_node, arm_of)

  lights, light_junction, light_axis, light_position, light_faces = (
      [], [], [], [], [])
  crosswalks, crosswalk_junction, crosswalk_axis = [], [], []
  peds = _PedGraph()
  ped_ends = {}  # (node, arm index) -> (right node, left node)
  for node, node_arms in enumerate(arms_by_node):
    light_of_arm = {}
    for a, arm in enumerate(node_arms):
      seg = segments[arm.segment]
      if signalised[node]:
        faces = tuple(f"f{node}a{a}{c[0]}" for c in rm.LIGHT_COLOURS)
        lights.append(rm.TrafficLight(
            id=f"l{node}a{a}", face_colours=dict(zip(faces, rm.LIGHT_COLOURS))))
        incoming = lane_table[(arm.segment, not arm.forward)]
        ends = [0.5 * (builder.lanes[i].left[-1] + builder.lanes[i].right[-1])
                for i in incoming]
        light_of_arm[a] = len(lights) - 1
        light_junction.append(node)
        light_axis.append(arm.axis)
        light_position.append(np.mean(ends, axis=0))
        light_faces.append(faces)
      has_crosswalk = len(node_arms) >= 3 and (
          signalised[node] or rng.random() < params.unsignalised_crosswalk_fraction)
      polygon, along = _crosswalk_polygon(nodes[node], arm, seg)
      right = peds.node(_ped_node(nodes[node], arm, seg, -1, along))
      left = peds.node(_ped_node(nodes[node], arm, seg, +1, along))
      ped_ends[(node, a)] = (right, left)
      if has_crosswalk:
        arm.crosswalk = len(crosswalks)
        crosswalks.append(rm.Crosswalk(id=f"c{node}a{a}", polygon=polygon))
        crosswalk_junction.append(node)
        # Walkers cross this arm alongside the traffic of the other axis.
        crosswalk_axis.append(1 - arm.axis if signalised[node] else -1)
        peds.edge(right, left, crosswalk=arm.crosswalk)
    _junction_connectors(builder, node, node_arms, segments, lane_table,
                         major_axis[node], light_of_arm)
    _corner_edges(peds, nodes[node], node_arms, segments, ped_ends, node)
  for index, seg in enumerate(segments):
    a_index = arms_by_node[seg.node_a].index(arm_of[(seg.node_a, index)])
    b_index = arms_by_node[seg.node_b].index(arm_of[(seg.node_b, index)])
    a_right, a_left = ped_ends[(seg.node_a, a_index)]
    b_right, b_left = ped_ends[(seg.node_b, b_index)]
    peds.edge(a_left, b_right)  # looking from a to b, a's left is b's right
    peds.edge(a_right, b_left)

  meta = builder.column
  return CityMap(
      road_map=rm.RoadMap(lanes=builder.lanes, crosswalks=crosswalks,
                          lights=lights),
      lane_kind=meta("kind", SEGMENT, np.int8),
      lane_junction=meta("junction", -1, np.int32),
      lane_arm=meta("arm", -1, np.int32),
      lane_width=meta("width", 3.3, np.float64),
      lane_speed_limit=meta("limit", 11.0, np.float64),
      lane_light=meta("light", -1, np.int32),
      lane_stop_sign=meta("stop_sign", False, bool),
      lane_movement=meta("movement", -1, np.int8),
      lane_major=meta("major", False, bool),
      lane_axis=meta("axis", -1, np.int8),
      lane_parking=meta("parking", False, bool),
      lane_outermost=meta("outermost", False, bool),
      junction_position=nodes,
      junction_signalised=signalised,
      junction_plan=plan,
      junction_offset=offset,
      light_junction=np.array(light_junction, np.int32),
      light_axis=np.array(light_axis, np.int32),
      light_position=np.array(light_position, np.float64).reshape(-1, 2),
      light_faces=light_faces,
      crosswalk_junction=np.array(crosswalk_junction, np.int32),
      crosswalk_walk_axis=np.array(crosswalk_axis, np.int32),
      ped_nodes=np.array(peds.nodes),
      ped_edges=np.array(peds.edges, np.int32),
      ped_edge_points=np.array(peds.points),
      ped_edge_crosswalk=np.array(peds.crosswalk, np.int32),
      building_corners=_building_footprints(nodes, segments, params),
  )


def _building_footprints(nodes, segments, params: MapParams) -> np.ndarray:
  """(NB, 4, 2) counter-clockwise footprints of the block buildings [m].

  A block is a grid cell; each of its sides is a street (the wall stands beyond
  that side's kerb, sidewalk and setback) or a removed segment (the wall is on
  its centre line). The corners are where consecutive walls meet.
  """
  by_ends = {(seg.node_a, seg.node_b): seg for seg in segments}
  node = lambda i, j: i * params.rows + j
  footprints = []
  for i in range(params.columns - 1):
    for j in range(params.rows - 1):
      ring = (node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1))
      walls = []
      for k in range(4):
        p, q = ring[k], ring[(k + 1) % 4]
        # The block lies left of p -> q (counter-clockwise ring): the kerb
        # right of q -> p.
        if (p, q) in by_ends:
          inset = by_ends[(p, q)].kerb(False) + SIDEWALK_M + BUILDING_SETBACK_M
        elif (q, p) in by_ends:
          inset = by_ends[(q, p)].kerb(True) + SIDEWALK_M + BUILDING_SETBACK_M
        else:
          inset = 0.0
        direction = _unit(nodes[q] - nodes[p])
        walls.append((nodes[p] + _left_normal(direction) * inset, direction))
      footprints.append([_line_intersection(*walls[k - 1], *walls[k])
                         for k in range(4)])
  return np.array(footprints, np.float64).reshape(-1, 4, 2)


def _progression_offset(node_xy: np.ndarray, node_arms, major_axis: int,
                        plan: np.ndarray, cycle: float, speed: float) -> float:
  """Cycle offset [s] that starts the major axis's green when a vehicle that
  left the city's edge at time 0 arrives at `speed` (a green wave along it).

  The wave runs towards increasing x (or y, for a road running mostly along
  y): consecutive lights of a road turn green one travel time apart.
  """
  arms = [arm for arm in node_arms if arm.axis == major_axis] or node_arms
  direction = np.abs(arms[0].outward)
  along = node_xy[0] if direction[0] >= direction[1] else node_xy[1]
  # `signals` runs axis 0's green from phase 0, axis 1's after axis 0's green,
  # yellow and all-red.
  green_start = 0.0 if major_axis == 0 else plan[0] + plan[2] + plan[3]
  return float((green_start - along / speed) % cycle)


def _corner_edges(peds, node_xy, node_arms, segments, ped_ends, node) -> None:
  """Joins each arm's left sidewalk end to the next arm's (counter-clockwise) right."""
  count = len(node_arms)
  for a, arm in enumerate(node_arms):
    b = (a + 1) % count
    other = node_arms[b]
    start, end = ped_ends[(node, a)][1], ped_ends[(node, b)][0]
    sweep = (_angle(other.outward) - _angle(arm.outward)) % (2 * np.pi)
    if count == 1:
      continue
    via = None
    if sweep > np.radians(200):  # around the outside of a bend: via the corner
      left_kerb = _arm_kerbs(arm, segments[arm.segment])[0]
      right_kerb = _arm_kerbs(other, segments[other.segment])[1]
      p = node_xy + _left_normal(arm.outward) * (left_kerb + 0.5 * SIDEWALK_M)
      q = node_xy - _left_normal(other.outward) * (right_kerb + 0.5 * SIDEWALK_M)
      via = _line_intersection(p, arm.outward, q, other.outward)
    peds.edge(start, end, via=via)
