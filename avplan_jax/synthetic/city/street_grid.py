"""The street grid of a city map: junction nodes, street segments, their arms.

A map is a grid of junction nodes (block lengths drawn per row and column, nodes
jittered by a few metres, a few interior street segments removed so that some
junctions become T-junctions) joined by straight two-way streets with 1-3 lanes per
direction, right-hand traffic. Each street (a grid row or column) keeps its lane
count, lane width, speed limit and kerb-side parking along its length.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax import host_geometry
from avplan_jax.synthetic.city import city_map as cm

# Lane use of each lane of an approach, by lane count (inner lane first).
_LANE_USE = {
    1: ((cm.THROUGH, cm.LEFT, cm.RIGHT),),
    2: ((cm.LEFT, cm.THROUGH), (cm.THROUGH, cm.RIGHT)),
    3: ((cm.LEFT,), (cm.THROUGH,), (cm.THROUGH, cm.RIGHT)),
}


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
        cm.PARKING_STRIP_M if park else cm.SHOULDER_M
    )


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
  return _Street(
      lanes=lanes,
      lane_width=float(rng.uniform(3.1, 3.6)),
      speed_limit=float(rng.choice(limit_mph)) * 0.44704,
      parking=(bool(rng.random() < 0.6), bool(rng.random() < 0.6)),
  )


def grid(rng: np.random.Generator, params: cm.MapParams):
  """Nodes (N, 2), segments and the per-node list of incident segment ids."""
  xs = np.concatenate(
      [
          [0.0],
          np.cumsum(
              rng.uniform(
                  params.block_min_m, params.block_max_m, params.columns - 1
              )
          ),
      ]
  )
  ys = np.concatenate(
      [
          [0.0],
          np.cumsum(
              rng.uniform(
                  params.block_min_m, params.block_max_m, params.rows - 1
              )
          ),
      ]
  )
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
  segments = _remove_some(
      rng, segments, len(nodes), params.removed_segment_fraction
  )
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
  for index in rng.permutation(len(segments))[: int(fraction * len(segments))]:
    seg = segments[index]
    if degree[seg.node_a] <= 3 or degree[seg.node_b] <= 3:
      continue
    trial = [s for s in kept if s is not seg]
    if _connected(trial, num_nodes):
      kept = trial
      degree[seg.node_a] -= 1
      degree[seg.node_b] -= 1
  return kept


def unit(v: np.ndarray) -> np.ndarray:
  return v / host_geometry.length_np(v)[..., None]


def left_normal(d: np.ndarray) -> np.ndarray:
  return np.stack([-d[..., 1], d[..., 0]], -1)


def heading_angle(v: np.ndarray) -> float:
  return float(np.arctan2(v[1], v[0]))


def _wrap(angle):
  return (angle + np.pi) % (2.0 * np.pi) - np.pi


def arms_by_node(nodes, segments):
  """Per node: its arms sorted counter-clockwise by outward direction."""
  arms = [[] for _ in range(len(nodes))]
  for index, seg in enumerate(segments):
    d = unit(nodes[seg.node_b] - nodes[seg.node_a])
    arms[seg.node_a].append(_Arm(index, d, True))
    arms[seg.node_b].append(_Arm(index, -d, False))
  for node_arms in arms:
    node_arms.sort(key=lambda arm: heading_angle(arm.outward))
  return arms


def arm_kerbs(arm: _Arm, seg: _Segment) -> tuple[float, float]:
  """(left, right) kerb distances seen looking out along the arm [m]."""
  # Outward along a forward arm is the segment's forward direction, whose right
  # kerb is kerb(True); its left kerb is the backward direction's right kerb.
  if arm.forward:
    return seg.kerb(False), seg.kerb(True)
  return seg.kerb(True), seg.kerb(False)


def assign_axes(node_arms) -> None:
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


def movement(incoming: np.ndarray, outgoing: np.ndarray) -> int | None:
  """THROUGH/LEFT/RIGHT from heading into the node to heading out, None for U."""
  turn = _wrap(heading_angle(outgoing) - heading_angle(incoming))
  if abs(turn) < np.pi / 4:
    return cm.THROUGH
  if np.pi / 4 <= turn < 3 * np.pi / 4:
    return cm.LEFT
  if -3 * np.pi / 4 < turn <= -np.pi / 4:
    return cm.RIGHT
  return None


def lane_uses(lanes: int, available: set) -> list[list[int]]:
  """Movements of each lane of an approach, restricted to the available ones."""
  uses = []
  for k, designed in enumerate(_LANE_USE[lanes]):
    use = [m for m in designed if m in available]
    if not use:  # e.g. a through lane at a T-junction: turn to the nearer side
      prefer = (cm.LEFT, cm.RIGHT) if k < lanes / 2 else (cm.RIGHT, cm.LEFT)
      use = [next(m for m in prefer + (cm.THROUGH,) if m in available)]
    uses.append(use)
  return uses
