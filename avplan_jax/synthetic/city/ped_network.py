"""The pedestrian network of a city map: sidewalks, corners and crosswalks.

Sidewalks are implicit: a band beyond each kerb (kerb = outermost lane
boundary plus the parking strip, if any). The pedestrian network (`CityMap.ped_*`)
has a node at each end of each junction arm's crossing line, sidewalk edges along
the blocks, short corner edges and crosswalk edges across arms with a crosswalk.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.city import street_grid


def crosswalk_polygon(node_xy, arm, seg) -> tuple[np.ndarray, float]:
  """(4, 2) crosswalk rectangle across an arm and its distance from the node."""
  near = arm.setback - cm.STOP_LINE_GAP_M - cm.CROSSWALK_WIDTH_M
  far = arm.setback - cm.STOP_LINE_GAP_M
  left_kerb, right_kerb = street_grid.arm_kerbs(arm, seg)
  n = street_grid.left_normal(arm.outward)
  corners = [
      (near, -right_kerb),
      (far, -right_kerb),
      (far, left_kerb),
      (near, left_kerb),
  ]
  polygon = np.array([node_xy + arm.outward * u + n * v for u, v in corners])
  return polygon, 0.5 * (near + far)


def ped_node(node_xy, arm, seg, side: int, along: float) -> np.ndarray:
  """Sidewalk point at the crossing line of an arm, side +1 left / -1 right."""
  left_kerb, right_kerb = street_grid.arm_kerbs(arm, seg)
  kerb = left_kerb if side > 0 else right_kerb
  return (
      node_xy
      + arm.outward * along
      + street_grid.left_normal(arm.outward)
      * side
      * (kerb + 0.5 * cm.SIDEWALK_M)
  )


def line_intersection(p, d, q, e) -> np.ndarray | None:
  matrix = np.stack([d, -e], -1)
  if abs(np.linalg.det(matrix)) < 1e-6:
    return None
  t = np.linalg.solve(matrix, q - p)
  return p + d * t[0]


class PedGraph:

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


def corner_edges(peds, node_xy, node_arms, segments, ped_ends, node) -> None:
  """Joins each arm's left sidewalk end to the next arm's (counter-clockwise) right."""
  count = len(node_arms)
  for a, arm in enumerate(node_arms):
    b = (a + 1) % count
    other = node_arms[b]
    start, end = ped_ends[(node, a)][1], ped_ends[(node, b)][0]
    sweep = (
        street_grid.heading_angle(other.outward)
        - street_grid.heading_angle(arm.outward)
    ) % (2 * np.pi)
    if count == 1:
      continue
    via = None
    if sweep > np.radians(200):  # around the outside of a bend: via the corner
      left_kerb = street_grid.arm_kerbs(arm, segments[arm.segment])[0]
      right_kerb = street_grid.arm_kerbs(other, segments[other.segment])[1]
      p = node_xy + street_grid.left_normal(arm.outward) * (
          left_kerb + 0.5 * cm.SIDEWALK_M
      )
      q = node_xy - street_grid.left_normal(other.outward) * (
          right_kerb + 0.5 * cm.SIDEWALK_M
      )
      via = line_intersection(p, arm.outward, q, other.outward)
    peds.edge(start, end, via=via)
