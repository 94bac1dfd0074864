"""Procedural city maps: the map model (constants, `MapParams`, `CityMap`).

A map is a grid of junction nodes joined by straight two-way streets with 1-3
lanes per direction, right-hand traffic (`street_grid.py`); lanes and junction
connectors (`lane_builder.py`); sidewalks and crosswalks (`ped_network.py`);
one building per block (`buildings.py`); `city_builder.generate_city_map` puts
them together.

Stop lines. A stop line is where a controlled incoming lane ends before its
junction: vehicles waiting for a light or a stop sign hold their front bumper just
before the end of that lane. Signalised approaches carry `light_ids`. Unsignalised
junctions are either two-way stops (the minor approaches have a stop sign and
give way to the major road) or, for some four-arm junctions, all-way stops
(every approach has a stop sign; first come, first served), both recorded in
`CityMap.lane_stop_sign`; two-arm bends are uncontrolled.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.data import road_map as rm

SEGMENT, CONNECTOR = 0, 1
THROUGH, LEFT, RIGHT = 0, 1, 2
RED, YELLOW, GREEN = 0, 1, 2  # index into road_map.LIGHT_COLOURS

PARKING_STRIP_M = (
    2.4  # kerb-side parking lane width (outside the driving lanes)
)
SHOULDER_M = 0.4  # kerb offset beyond the outermost lane without parking
SIDEWALK_M = 3.5
BUILDING_SETBACK_M = 1.0  # from the sidewalk's outer edge to the building wall
CROSSWALK_WIDTH_M = 3.0
STOP_LINE_GAP_M = 1.0  # from the stop line to the near edge of the crosswalk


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
      in `traffic/network.py`).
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
