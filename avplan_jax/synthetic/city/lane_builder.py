"""Lanes of a city map: street segment lanes and junction connectors.

A street segment carries one `Lane` per direction and lane, from the stop
line at one junction to the start of the junction area at the next. Junctions are
crossed on *connector* lanes (one per allowed movement of an incoming lane: through,
left, right), which join the end of an incoming lane to the start of an outgoing
one. Lane use per approach with n lanes: n = 1 all movements; n = 2 inner lane left
+ through, outer lane through + right; n = 3 inner lane left only (a turn lane),
middle through, outer through + right (T-junctions fall back to what exists).
"""

from __future__ import annotations

import numpy as np

from avplan_jax.data import road_map as rm
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.city import street_grid

_CROSSWALK_KERB_GAP_M = 0.5  # from the crossing street's kerb to the crosswalk
_SKEW_MARGIN_M = 1.0  # junction setback margin for non-orthogonal arms


def _bezier(p0, h0, p1, h1, num=16) -> np.ndarray:
  """(num, 2) cubic Bezier from p0 heading h0 to p1 heading h1."""
  reach = 0.42 * float(np.linalg.norm(p1 - p0))
  c0, c1 = p0 + h0 * reach, p1 - h1 * reach
  t = np.linspace(0.0, 1.0, num)[:, None]
  return (
      (1 - t) ** 3 * p0
      + 3 * (1 - t) ** 2 * t * c0
      + 3 * (1 - t) * t**2 * c1
      + t**3 * p1
  )


def _offset_polyline(centre: np.ndarray, offset: float) -> np.ndarray:
  """(n, 2) polyline shifted by `offset` to its left (negative: right)."""
  tangent = np.gradient(centre, axis=0)
  return centre + street_grid.left_normal(street_grid.unit(tangent)) * offset


class Builder:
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


def segment_lanes(builder, nodes, segments, arms_by_node, arm_of):
  """Adds every street lane; returns {(segment, forward): [lane index by k]}."""
  table = {}
  for index, seg in enumerate(segments):
    for forward in (True, False):
      start, end = (
          (seg.node_a, seg.node_b) if forward else (seg.node_b, seg.node_a)
      )
      d = street_grid.unit(nodes[end] - nodes[start])
      right = -street_grid.left_normal(d)
      p_start = nodes[start] + d * arm_of[(start, index)].setback
      p_end = nodes[end] - d * arm_of[(end, index)].setback
      width, n = seg.street.lane_width, seg.street.lanes
      ids = []
      for k in range(n):
        left_line = np.stack([p_start, p_end]) + right * (k * width)
        right_line = np.stack([p_start, p_end]) + right * ((k + 1) * width)
        lane = rm.Lane(
            id=f"s{index}{'f' if forward else 'b'}{k}",
            left=left_line,
            right=right_line,
        )
        ids.append(
            builder.add(
                lane,
                kind=cm.SEGMENT,
                junction=end,
                arm=arms_by_node[end].index(arm_of[(end, index)]),
                width=width,
                limit=seg.street.speed_limit,
                outermost=(k == n - 1),
                parking=(
                    k == n - 1 and seg.street.parking[0 if forward else 1]
                ),
            )
        )
      for k, lane_index in enumerate(ids):
        lane = builder.lanes[lane_index]
        lane.left_neighbour = builder.lanes[ids[k - 1]].id if k > 0 else None
        lane.right_neighbour = (
            builder.lanes[ids[k + 1]].id if k + 1 < n else None
        )
      table[(index, forward)] = ids
  return table


def junction_connectors(
    builder, node, node_arms, segments, lane_table, major_axis, light_of_arm
):
  """Adds the connectors of one junction and links them as successors."""
  for a, arm_in in enumerate(node_arms):
    seg_in = segments[arm_in.segment]
    incoming = lane_table[(arm_in.segment, not arm_in.forward)]
    heading_in = -arm_in.outward
    targets = {}
    for b, arm_out in enumerate(node_arms):
      if b != a:
        movement = street_grid.movement(heading_in, arm_out.outward)
        if movement is not None and movement not in targets:
          targets[movement] = b
    uses = street_grid.lane_uses(seg_in.street.lanes, set(targets))
    left_rank = right_rank = 0
    for k, use in enumerate(uses):
      lane_in = builder.lanes[incoming[k]]
      successors = []
      for movement in use:
        b = targets[movement]
        outgoing = lane_table[(node_arms[b].segment, node_arms[b].forward)]
        if movement == cm.THROUGH:
          k_out = min(k, len(outgoing) - 1)
        elif movement == cm.LEFT:
          k_out = min(left_rank, len(outgoing) - 1)
        else:
          k_out = max(len(outgoing) - 1 - right_rank, 0)
        lane_out = builder.lanes[outgoing[k_out]]
        p0 = 0.5 * (lane_in.left[-1] + lane_in.right[-1])
        p1 = 0.5 * (lane_out.left[0] + lane_out.right[0])
        h0 = street_grid.unit(lane_in.left[-1] - lane_in.left[0])
        h1 = street_grid.unit(lane_out.left[-1] - lane_out.left[0])
        centre = _bezier(p0, h0, p1, h1)
        width = builder.meta[incoming[k]]["width"]
        connector = rm.Lane(
            id=f"j{node}a{a}k{k}b{b}o{k_out}",
            left=_offset_polyline(centre, 0.5 * width),
            right=_offset_polyline(centre, -0.5 * width),
            successors=(lane_out.id,),
        )
        successors.append(
            builder.add(
                connector,
                kind=cm.CONNECTOR,
                junction=node,
                arm=a,
                width=width,
                limit=builder.meta[outgoing[k_out]]["limit"],
                movement=movement,
                axis=arm_in.axis,
                major=(arm_in.axis == major_axis),
            )
        )
      left_rank += cm.LEFT in use
      right_rank += cm.RIGHT in use
      lane_in.successors = tuple(builder.lanes[i].id for i in successors)
      meta = builder.meta[incoming[k]]
      meta["light"] = light_of_arm.get(a, -1)
      meta["stop_sign"] = (
          light_of_arm == {}
          and len(node_arms) >= 3
          and (arm_in.axis != major_axis or major_axis < 0)
      )
      if a in light_of_arm:
        lane_in.light_ids = (f"l{node}a{a}",)


def setbacks(node_arms, segments) -> None:
  for arm in node_arms:
    others = [
        max(street_grid.arm_kerbs(o, segments[o.segment]))
        for o in node_arms
        if o is not arm
    ]
    clear = max(others) if others else 0.0
    arm.setback = (
        clear
        + _CROSSWALK_KERB_GAP_M
        + cm.CROSSWALK_WIDTH_M
        + cm.STOP_LINE_GAP_M
        + _SKEW_MARGIN_M
    )
