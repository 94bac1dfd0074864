"""Builds a city map from a seed: grid, lanes, junction control, peds, buildings.

Lights. Each approach of a signalised junction has one light with three faces (red,
yellow, green) controlling all its incoming lanes. A junction's plan has two axes
(pairs of opposite approaches): axis 0 green, yellow, all-red, axis 1 green,
yellow, all-red; it repeats with a per-junction offset (`traffic/signals.py`).
"""

from __future__ import annotations

import numpy as np

from avplan_jax.data import road_map as rm
from avplan_jax.synthetic.city import buildings
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.city import lane_builder
from avplan_jax.synthetic.city import ped_network
from avplan_jax.synthetic.city import street_grid

# The map's own random stream ("map" in ASCII), apart from the scenes'.
MAP_STREAM = 0x6D6170


def generate_city_map(
    seed: int, params: cm.MapParams = cm.MapParams()
) -> cm.CityMap:
  """A deterministic procedural city for `seed` (see the module docstring)."""
  rng = np.random.default_rng([seed, MAP_STREAM])
  nodes, segments = street_grid.grid(rng, params)
  arms_by_node = street_grid.arms_by_node(nodes, segments)
  arm_of = {}
  for node, node_arms in enumerate(arms_by_node):
    street_grid.assign_axes(node_arms)
    lane_builder.setbacks(node_arms, segments)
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
    lanes_by_axis = [
        sum(
            segments[a.segment].street.lanes
            for a in node_arms
            if a.axis == axis
        )
        for axis in (0, 1)
    ]
    # The major road: the one with the widest arm (a main road over a side
    # street), else the one with more lanes in all.
    widest = [
        max(
            [
                segments[a.segment].street.lanes
                for a in node_arms
                if a.axis == axis
            ]
            or [0]
        )
        for axis in (0, 1)
    ]
    main_roads = sum(lanes >= 2 for lanes in widest)
    chance = (
        params.signalised_residential_fraction,
        params.signalised_side_street_fraction,
        params.signalised_fraction,
    )[main_roads]
    chance = {4: chance, 3: 0.5 * chance}.get(arms, 0.0)
    signalised[node] = rng.random() < chance
    major_axis[node] = int(
        (widest[1], lanes_by_axis[1]) > (widest[0], lanes_by_axis[0])
    )
    if (
        not signalised[node]
        and arms == 4
        and main_roads == 0
        and rng.random() < params.all_way_stop_fraction
    ):
      major_axis[node] = -1  # all-way stop: no major road
    yellow, all_red = rng.uniform(3.5, 4.0), rng.uniform(1.5, 2.5)
    greens = cycle - 2.0 * (yellow + all_red)
    # The busier axis (more lanes) gets the larger share of the green; where
    # a side street crosses a main road, the main road most of it (as an
    # actuated signal gives the side street green only for its few cars).
    share = rng.uniform(
        *(
            params.side_street_major_green_share
            if main_roads == 1
            else params.major_green_share
            if (widest[0], lanes_by_axis[0]) != (widest[1], lanes_by_axis[1])
            else (0.5, 0.6)
        )
    )
    major = max(int(major_axis[node]), 0)  # (-1: an all-way stop, no lights)
    green = np.zeros(2)
    green[major], green[1 - major] = share * greens, (1.0 - share) * greens
    plan[node] = (green[0], green[1], yellow, all_red)
    offset[node] = _progression_offset(
        nodes[node],
        node_arms,
        major,
        plan[node],
        cycle,
        params.progression_speed_mps,
    )

  builder = lane_builder.Builder()
  lane_table = lane_builder.segment_lanes(
      builder, nodes, segments, arms_by_node, arm_of
  )

  lights, light_junction, light_axis, light_position, light_faces = (
      [],
      [],
      [],
      [],
      [],
  )
  crosswalks, crosswalk_junction, crosswalk_axis = [], [], []
  peds = ped_network.PedGraph()
  ped_ends = {}  # (node, arm index) -> (right node, left node)
  for node, node_arms in enumerate(arms_by_node):
    light_of_arm = {}
    for a, arm in enumerate(node_arms):
      seg = segments[arm.segment]
      if signalised[node]:
        faces = tuple(f"f{node}a{a}{c[0]}" for c in rm.LIGHT_COLOURS)
        lights.append(
            rm.TrafficLight(
                id=f"l{node}a{a}",
                face_colours=dict(zip(faces, rm.LIGHT_COLOURS)),
            )
        )
        incoming = lane_table[(arm.segment, not arm.forward)]
        ends = [
            0.5 * (builder.lanes[i].left[-1] + builder.lanes[i].right[-1])
            for i in incoming
        ]
        light_of_arm[a] = len(lights) - 1
        light_junction.append(node)
        light_axis.append(arm.axis)
        light_position.append(np.mean(ends, axis=0))
        light_faces.append(faces)
      has_crosswalk = len(node_arms) >= 3 and (
          signalised[node]
          or rng.random() < params.unsignalised_crosswalk_fraction
      )
      polygon, along = ped_network.crosswalk_polygon(nodes[node], arm, seg)
      right = peds.node(ped_network.ped_node(nodes[node], arm, seg, -1, along))
      left = peds.node(ped_network.ped_node(nodes[node], arm, seg, +1, along))
      ped_ends[(node, a)] = (right, left)
      if has_crosswalk:
        arm.crosswalk = len(crosswalks)
        crosswalks.append(rm.Crosswalk(id=f"c{node}a{a}", polygon=polygon))
        crosswalk_junction.append(node)
        # Walkers cross this arm alongside the traffic of the other axis.
        crosswalk_axis.append(1 - arm.axis if signalised[node] else -1)
        peds.edge(right, left, crosswalk=arm.crosswalk)
    lane_builder.junction_connectors(
        builder,
        node,
        node_arms,
        segments,
        lane_table,
        major_axis[node],
        light_of_arm,
    )
    ped_network.corner_edges(
        peds, nodes[node], node_arms, segments, ped_ends, node
    )
  for index, seg in enumerate(segments):
    a_index = arms_by_node[seg.node_a].index(arm_of[(seg.node_a, index)])
    b_index = arms_by_node[seg.node_b].index(arm_of[(seg.node_b, index)])
    a_right, a_left = ped_ends[(seg.node_a, a_index)]
    b_right, b_left = ped_ends[(seg.node_b, b_index)]
    peds.edge(a_left, b_right)  # looking from a to b, a's left is b's right
    peds.edge(a_right, b_left)

  meta = builder.column
  return cm.CityMap(
      road_map=rm.RoadMap(
          lanes=builder.lanes, crosswalks=crosswalks, lights=lights
      ),
      lane_kind=meta("kind", cm.SEGMENT, np.int8),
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
      building_corners=buildings.building_footprints(nodes, segments, params),
  )


def _progression_offset(
    node_xy: np.ndarray,
    node_arms,
    major_axis: int,
    plan: np.ndarray,
    cycle: float,
    speed: float,
) -> float:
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
