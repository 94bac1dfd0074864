"""The real L5 semantic map (`semantic_map.pb`) as the project's `RoadMap`.

`semantic_map.pb` is a protobuf `MapFragment`: a list of `MapElement`s, each a
`GlobalId` and one element (lane, traffic control element, road segment, node,
junction, ...). This module owns the subset of the published
`road_network.proto` schema that the planner needs, declared in Python (no
protoc); protobuf skips unknown fields, so the subset parses full files.

What is read (lanes, crosswalks, traffic lights), where the reader differs
from l5kit's on purpose and what bad input does: `read_semantic_map_bytes`;
element ids: `_decode_id`; a lane's lights: `_lane_lights`; coordinates:
`_to_world_xy`.
"""

from __future__ import annotations

import collections
import dataclasses
import os
from typing import Mapping, Sequence

from absl import logging
import numpy as np
import tqdm
from google.protobuf import descriptor_pb2
from google.protobuf import descriptor_pool
from google.protobuf import message as protobuf_message
from google.protobuf import message_factory
from google.protobuf import unknown_fields

from avplan_jax.data import geodetic
from avplan_jax.data import road_map as rm

# ------------------------------------------------------------------ the schema

_PACKAGE = "avplan_jax.l5_semantic_map"  # private: no clash with l5kit's pool
_F = descriptor_pb2.FieldDescriptorProto

# Face kinds (TrafficControlElement oneof members) and the colour each shows,
# with their field numbers in road_network.proto.
FACE_KINDS: dict[str, tuple[int, str]] = {
    "signal_flashing_yellow": (9, "yellow"),
    "signal_flashing_red": (10, "red"),
    "signal_red_face": (11, "red"),
    "signal_yellow_face": (12, "yellow"),
    "signal_green_face": (13, "green"),
    "signal_left_arrow_red_face": (30, "red"),
    "signal_left_arrow_yellow_face": (36, "yellow"),
    "signal_left_arrow_green_face": (31, "green"),
    "signal_right_arrow_red_face": (32, "red"),
    "signal_right_arrow_yellow_face": (37, "yellow"),
    "signal_right_arrow_green_face": (33, "green"),
    "signal_upper_left_arrow_red_face": (38, "red"),
    "signal_upper_left_arrow_yellow_face": (39, "yellow"),
    "signal_upper_left_arrow_green_face": (40, "green"),
    "signal_upper_right_arrow_red_face": (41, "red"),
    "signal_upper_right_arrow_yellow_face": (42, "yellow"),
    "signal_upper_right_arrow_green_face": (43, "green"),
    "signal_red_u_turn": (44, "red"),
    "signal_yellow_u_turn": (45, "yellow"),
    "signal_green_u_turn": (46, "green"),
}
# MapElement.Element kinds the reader does not use, declared (as empty messages)
# only so that the stats can say what a map held.
_OTHER_ELEMENT_KINDS = {
    "segment": 1,
    "node": 2,
    "junction": 5,
    "segment_sequence": 6,
    "annotated_shape": 8,
}
FACE_GROUP_PREFIX = "faces:"
ZARR_ID_CHARS = 16  # the zarr stores face and light ids as <U16


def _field(name, number, kind, type_name=None, repeated=False, oneof=None):
  field = _F(
      name=name,
      number=number,
      type=kind,
      label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL,
  )
  if type_name:
    field.type_name = f".{_PACKAGE}.{type_name}"
  if oneof is not None:
    field.oneof_index = oneof
  return field


def _message(name, fields, nested=(), oneofs=()):
  proto = descriptor_pb2.DescriptorProto(name=name)
  proto.field.extend(fields)
  proto.nested_type.extend(nested)
  for oneof in oneofs:
    proto.oneof_decl.add(name=oneof)
  return proto


def _schema() -> descriptor_pb2.FileDescriptorProto:
  """The subset of road_network.proto read here (names and numbers as published)."""
  msg, i32, s32, f32 = (
      _F.TYPE_MESSAGE,
      _F.TYPE_SFIXED32,
      _F.TYPE_SINT32,
      _F.TYPE_FLOAT,
  )
  gid = "GlobalId"
  boundary = _message(
      "Boundary",
      [
          _field("vertex_deltas_x_cm", 1, s32, repeated=True),
          _field("vertex_deltas_y_cm", 2, s32, repeated=True),
          _field("vertex_deltas_z_cm", 3, s32, repeated=True),
      ],
  )
  lane = _message(
      "Lane",
      [
          _field("geo_frame", 2, msg, "GeoFrame"),
          _field("left_boundary", 3, msg, "Lane.Boundary"),
          _field("right_boundary", 4, msg, "Lane.Boundary"),
          _field("lanes_ahead", 5, msg, gid, repeated=True),
          _field("adjacent_lane_change_left", 6, msg, gid),
          _field("adjacent_lane_change_right", 7, msg, gid),
          _field("traffic_controls", 8, msg, gid, repeated=True),
      ],
      nested=[boundary],
  )
  tce_type = 0  # index of the oneof "Type"
  control_fields = [
      _field(
          "traffic_light",
          29,
          msg,
          "TrafficControlElement.TrafficLight",
          oneof=tce_type,
      ),
      _field(
          "pedestrian_crosswalk",
          16,
          msg,
          "TrafficControlElement.PedestrianCrosswalk",
          oneof=tce_type,
      ),
  ]
  control_fields += [
      _field(
          kind,
          number,
          msg,
          "TrafficControlElement.TrafficLightFaceState",
          oneof=tce_type,
      )
      for kind, (number, _) in FACE_KINDS.items()
  ]
  control_fields += [
      _field("geo_frame", 2, msg, "GeoFrame"),
      _field("points_x_deltas_cm", 3, s32, repeated=True),
      _field("points_y_deltas_cm", 4, s32, repeated=True),
      _field("points_z_deltas_cm", 5, s32, repeated=True),
  ]
  control = _message(
      "TrafficControlElement",
      control_fields,
      nested=[
          _message(
              "TrafficLight",
              [_field("face_states", 3, msg, gid, repeated=True)],
          ),
          _message("PedestrianCrosswalk", []),
          _message("TrafficLightFaceState", []),
      ],
      oneofs=["Type"],
  )
  element_kinds = [
      _field("lane", 3, msg, "Lane", oneof=0),
      _field(
          "traffic_control_element", 4, msg, "TrafficControlElement", oneof=0
      ),
  ]
  element_kinds += [
      _field(kind, number, msg, "MapElement.Other", oneof=0)
      for kind, number in _OTHER_ELEMENT_KINDS.items()
  ]
  element = _message("Element", element_kinds, oneofs=["element"])
  file = descriptor_pb2.FileDescriptorProto(
      name="avplan_jax_l5_semantic_map_subset.proto",
      package=_PACKAGE,
      syntax="proto3",
  )
  file.message_type.extend(
      [
          _message(gid, [_field("id", 1, _F.TYPE_BYTES)]),
          _message(
              "GeoLocation",
              [
                  _field("lat_e7", 1, i32),
                  _field("lng_e7", 2, i32),
                  _field("altitude_cm", 3, s32, oneof=0),
              ],
              oneofs=["Altitude"],
          ),
          _message(
              "GeoFrame",
              [
                  _field("origin", 1, msg, "GeoLocation"),
                  _field("bearing_degrees", 2, f32),
              ],
          ),
          lane,
          control,
          _message(
              "MapElement",
              [
                  _field("id", 1, msg, gid),
                  _field("element", 2, msg, "MapElement.Element"),
              ],
              nested=[element, _message("Other", [])],
          ),
          _message(
              "MapFragment",
              [
                  _field("name", 1, _F.TYPE_STRING),
                  _field("elements", 2, msg, "MapElement", repeated=True),
              ],
          ),
      ]
  )
  return file


def _message_classes() -> dict[str, type]:
  pool = descriptor_pool.DescriptorPool()
  pool.Add(_schema())
  names = (
      "GlobalId",
      "GeoLocation",
      "GeoFrame",
      "Lane",
      "TrafficControlElement",
      "MapElement",
      "MapFragment",
  )
  return {
      name: message_factory.GetMessageClass(
          pool.FindMessageTypeByName(f"{_PACKAGE}.{name}")
      )
      for name in names
  }


_CLASSES = _message_classes()
# Message classes of the schema subset, for building maps (the writer, tests).
GlobalId = _CLASSES["GlobalId"]
GeoLocation = _CLASSES["GeoLocation"]
TrafficControlElement = _CLASSES["TrafficControlElement"]
MapElement = _CLASSES["MapElement"]
MapFragment = _CLASSES["MapFragment"]


# ------------------------------------------------------------------- the stats

# Problems the reader recovers from (skip the element or drop the reference).
ELEMENT_WITHOUT_ID = "element_without_id"
ID_NOT_UTF8 = "id_not_utf8"
DUPLICATE_ID = "duplicate_id"
LANE_WITHOUT_GEO_FRAME = "lane_without_geo_frame"
LANE_BAD_BOUNDARY = "lane_bad_boundary"
CROSSWALK_BAD_POLYGON = "crosswalk_bad_polygon"
LANE_MISSING_SUCCESSOR = "lane_missing_successor"
LANE_MISSING_NEIGHBOUR = "lane_missing_neighbour"
LANE_MISSING_CONTROL = "lane_missing_control"
LIGHT_MISSING_FACE = "light_missing_face"
FACE_WITHOUT_LIGHT = "face_without_light"
FACE_ID_TOO_LONG = "face_id_too_long_for_zarr"
_MAX_EXAMPLES = 5


@dataclasses.dataclass
class MapReadStats:
  """What `read_semantic_map` found.

  Attributes:
    source: the map file.
    elements: number of `MapElement`s in the file.
    kinds: element kind -> count as found in the file ("lane",
      "pedestrian_crosswalk", "traffic_light", "face", "other_control",
      "segment", "node", ...; "unknown" for kinds outside the schema subset).
    kept: "lanes", "crosswalks", "traffic_lights", "face_groups" -> number in
      the returned `RoadMap`.
    problems: problem name (module constants) -> count.
    examples: problem name -> the first few messages naming the element.
  """

  source: str
  elements: int = 0
  kinds: collections.Counter = dataclasses.field(
      default_factory=collections.Counter
  )
  kept: dict = dataclasses.field(default_factory=dict)
  problems: collections.Counter = dataclasses.field(
      default_factory=collections.Counter
  )
  examples: dict = dataclasses.field(default_factory=dict)

  def summary(self) -> str:
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(self.kinds.items()))
    kept = ", ".join(f"{k} {v}" for k, v in self.kept.items())
    text = f"{self.source}: {self.elements} elements ({kinds}); kept {kept}"
    if self.problems:
      text += "; problems: " + ", ".join(
          f"{k} {v} (e.g. {self.examples[k][0]})"
          for k, v in sorted(self.problems.items())
      )
    return text


class _ProblemLog:
  """Counts recoverable problems, or raises on the first one when strict."""

  def __init__(self, stats: MapReadStats, strict: bool):
    self._stats, self._strict = stats, strict

  def __call__(self, problem: str, message: str) -> None:
    text = f"{self._stats.source}: {message}"
    if self._strict:
      raise ValueError(f"{text} [{problem}]")
    self._stats.problems[problem] += 1
    examples = self._stats.examples.setdefault(problem, [])
    if len(examples) < _MAX_EXAMPLES:
      examples.append(text)


# ------------------------------------------------------------ parsing elements


@dataclasses.dataclass
class _LocalGeometry:
  """Polylines of one element in its local frame [m]; frame as stored."""

  frame: tuple[
      float, float, float, float
  ]  # lat_deg, lng_deg, alt_m, bearing_deg
  polylines: list[np.ndarray]  # each (n, 3)


@dataclasses.dataclass
class _Parsed:
  """The elements of a fragment, sorted by kind; geometry still local."""

  lanes: dict = dataclasses.field(default_factory=dict)  # id -> Lane message
  lane_geometry: dict = dataclasses.field(
      default_factory=dict
  )  # id -> _LocalGeometry
  crosswalk_geometry: dict = dataclasses.field(default_factory=dict)
  light_faces: dict = dataclasses.field(
      default_factory=dict
  )  # id -> [face ids]
  face_colours: dict = dataclasses.field(default_factory=dict)  # id -> colour
  control_ids: set = dataclasses.field(default_factory=set)  # every control


def parse_fragment(data: bytes, source: str):
  """Bytes of a `semantic_map.pb` -> `MapFragment` message; errors name `source`."""
  if not data:
    raise ValueError(f"{source}: the file is empty, not a semantic map")
  try:
    fragment = MapFragment.FromString(data)
  except protobuf_message.DecodeError as e:
    raise ValueError(f"{source}: not a protobuf MapFragment ({e})") from e
  # Protobuf skips unknown fields, so arbitrary bytes can parse; a MapFragment's
  # top level holds only its name (1) and elements (2).
  stray = sorted(
      {f.field_number for f in unknown_fields.UnknownFieldSet(fragment)}
  )
  if stray:
    raise ValueError(
        f"{source}: not a MapFragment (top-level field numbers "
        f"{stray[:5]} are not part of the schema)"
    )
  return fragment


def _geo_frame(frame) -> tuple[float, float, float, float]:
  origin = frame.origin
  altitude = (
      origin.altitude_cm / 100.0 if origin.HasField("altitude_cm") else 0.0
  )
  return (
      origin.lat_e7 / 1e7,
      origin.lng_e7 / 1e7,
      altitude,
      float(frame.bearing_degrees),
  )


def _cumulative_cm(x, y, z) -> np.ndarray | None:
  """Vertex delta lists [cm] -> (n, 3) vertices [m]; None if malformed.

  z may be absent (all zero); x and y must have the same length.
  """
  n = len(x)
  if len(y) != n or (len(z) not in (0, n)):
    return None
  deltas = np.zeros((n, 3), np.float64)
  deltas[:, 0], deltas[:, 1] = x, y
  if len(z):
    deltas[:, 2] = z
  return np.cumsum(deltas, axis=0) / 100.0


# Ids: a `GlobalId` holds bytes; the element's id is those bytes decoded as
# UTF-8 (l5kit does the same), which is exactly what the zarr's `<U16` `face_id`
# and `traffic_light_id` columns hold (e.g. "vuem", "LhR9").
def _decode_id(gid, index: int, kind: str, problem: _ProblemLog) -> str | None:
  raw = gid.id
  if not raw:
    problem(ELEMENT_WITHOUT_ID, f"element #{index} ({kind}) has no id; skipped")
    return None
  try:
    return raw.decode("utf-8")
  except UnicodeDecodeError:
    problem(
        ID_NOT_UTF8,
        f"element #{index} ({kind}) id {raw!r} is not UTF-8; " "skipped",
    )
    return None


def _element_kind(element) -> str:
  kind = element.element.WhichOneof("element")
  if kind != "traffic_control_element":
    return kind or "unknown"
  control = element.element.traffic_control_element.WhichOneof("Type")
  if control in FACE_KINDS:
    return "face"
  return control or "other_control"


def _parse_lane(lane, lane_id, index, parsed, problem):
  where = f"lane {lane_id!r} (element #{index})"
  if not lane.HasField("geo_frame"):
    problem(LANE_WITHOUT_GEO_FRAME, f"{where} has no geo_frame; skipped")
    return
  sides = []
  for side in ("left_boundary", "right_boundary"):
    boundary = getattr(lane, side)
    vertices = _cumulative_cm(
        boundary.vertex_deltas_x_cm,
        boundary.vertex_deltas_y_cm,
        boundary.vertex_deltas_z_cm,
    )
    if vertices is None or len(vertices) < 2:
      detail = (
          "x/y/z delta lists differ in length"
          if vertices is None
          else f"{len(vertices)} vertices (need >= 2)"
      )
      problem(LANE_BAD_BOUNDARY, f"{where} {side}: {detail}; skipped")
      return
    sides.append(vertices)
  parsed.lanes[lane_id] = lane
  parsed.lane_geometry[lane_id] = _LocalGeometry(
      _geo_frame(lane.geo_frame), sides
  )


def _parse_crosswalk(control, element_id, index, parsed, problem):
  where = f"crosswalk {element_id!r} (element #{index})"
  vertices = _cumulative_cm(
      control.points_x_deltas_cm,
      control.points_y_deltas_cm,
      control.points_z_deltas_cm,
  )
  if not control.HasField("geo_frame") or vertices is None or len(vertices) < 3:
    detail = (
        "no geo_frame"
        if not control.HasField("geo_frame")
        else "x/y/z delta lists differ in length"
        if vertices is None
        else f"{len(vertices)} points (need >= 3)"
    )
    problem(CROSSWALK_BAD_POLYGON, f"{where}: {detail}; skipped")
    return
  parsed.crosswalk_geometry[element_id] = _LocalGeometry(
      _geo_frame(control.geo_frame), [vertices]
  )


def _sort_elements(
    fragment, source: str, problem: _ProblemLog, stats: MapReadStats
) -> _Parsed:
  """One pass over the elements: ids, kinds, local geometry."""
  parsed = _Parsed()
  seen: set[str] = set()
  elements = fragment.elements
  stats.elements = len(elements)
  for index, element in enumerate(
      tqdm.tqdm(
          elements,
          desc=f"semantic map {os.path.basename(source)}",
          unit="element",
          disable=len(elements) < 20_000,
          leave=False,
      )
  ):
    kind = _element_kind(element)
    stats.kinds[kind] += 1
    element_id = _decode_id(element.id, index, kind, problem)
    if element_id is None:
      continue
    if element_id in seen:
      problem(
          DUPLICATE_ID,
          f"element #{index} ({kind}) repeats id " f"{element_id!r}; skipped",
      )
      continue
    seen.add(element_id)
    if kind == "lane":
      _parse_lane(element.element.lane, element_id, index, parsed, problem)
      continue
    if element.element.WhichOneof("element") != "traffic_control_element":
      continue
    parsed.control_ids.add(element_id)
    control = element.element.traffic_control_element
    if kind == "pedestrian_crosswalk":
      _parse_crosswalk(control, element_id, index, parsed, problem)
    elif kind == "traffic_light":
      parsed.light_faces[element_id] = [
          f.id.decode("utf-8", "replace")
          for f in control.traffic_light.face_states
      ]
    elif kind == "face":
      parsed.face_colours[element_id] = FACE_KINDS[control.WhichOneof("Type")][
          1
      ]
  return parsed


# -------------------------------------------------------------------- geometry


def _to_world_xy(
    geometries: Sequence[_LocalGeometry], ecef_to_world: np.ndarray
) -> list[list[np.ndarray]]:
  """Local polylines of many elements -> world (n, 2), in one vectorised pass.

  Coordinates go local frame -> ECEF -> world with `geodetic` and the dataset's
  `meta.json`; only world x, y are kept.
  """
  if not geometries:
    return []
  frames = np.asarray([g.frame for g in geometries], np.float64)  # (E, 4)
  origins = geodetic.geodetic_to_ecef(frames[:, 0], frames[:, 1], frames[:, 2])
  axes = geodetic.local_frame_axes(frames[:, 0], frames[:, 1], frames[:, 3])
  polylines = [p for g in geometries for p in g.polylines]
  owner = np.repeat(
      np.arange(len(geometries)),
      [sum(len(p) for p in g.polylines) for g in geometries],
  )
  points = np.concatenate(polylines)  # (P, 3)
  world = geodetic.local_to_world(
      points[:, None], axes[owner], origins[owner], ecef_to_world
  )[:, 0, :2]
  pieces = np.split(world, np.cumsum([len(p) for p in polylines])[:-1])
  out, start = [], 0
  for g in geometries:
    out.append(pieces[start : start + len(g.polylines)])
    start += len(g.polylines)
  return out


# ---------------------------------------------------------------- the RoadMap


def _lane_lights(lane_id, controls, parsed, lights, face_groups, problem):
  """The `light_ids` of a lane from the controls it names.

  Lights and lanes: a lane's `traffic_controls` name traffic-light elements
  and/or individual face elements; the lit faces a lane names colour it (l5kit's
  rule). To keep that precision in the `RoadMap` model, when the faces a lane
  names are exactly all the faces of the lights it names, its `light_ids` are
  those lights; otherwise it gets a face-group light `faces:<id>,<id>,...`
  (added to `RoadMap.lights`) holding just the named faces, so
  `road_map.lane_states` colours it by exactly those. A lane naming lights but
  no faces is coloured by all their faces. Other controls (stop signs, ...) are
  not part of the model.
  """
  named_lights, named_faces = [], []
  for control_id in dict.fromkeys(controls):  # dedupe, keep order
    if control_id in parsed.light_faces:
      named_lights.append(control_id)
    elif control_id in parsed.face_colours:
      named_faces.append(control_id)
    elif control_id not in parsed.control_ids:
      problem(
          LANE_MISSING_CONTROL,
          f"lane {lane_id!r} traffic_controls names "
          f"{control_id!r}, which is not a traffic control element of the map",
      )
  faces_of_lights = {
      f for light in named_lights for f in lights[light].face_colours
  }
  if not named_faces or set(named_faces) == faces_of_lights:
    return tuple(named_lights)
  group_id = FACE_GROUP_PREFIX + ",".join(sorted(named_faces))
  face_groups.setdefault(
      group_id,
      rm.TrafficLight(
          group_id, {f: parsed.face_colours[f] for f in sorted(named_faces)}
      ),
  )
  return (group_id,)


def _build_lights(parsed: _Parsed, problem: _ProblemLog) -> dict:
  lights, owned = {}, set()
  for light_id, faces in parsed.light_faces.items():
    colours = {}
    for face_id in faces:
      if face_id in parsed.face_colours:
        colours[face_id] = parsed.face_colours[face_id]
        owned.add(face_id)
      else:
        problem(
            LIGHT_MISSING_FACE,
            f"traffic light {light_id!r} face_states names "
            f"{face_id!r}, which is not a face element of the map",
        )
    lights[light_id] = rm.TrafficLight(light_id, colours)
  for face_id in parsed.face_colours:
    if face_id not in owned:
      problem(
          FACE_WITHOUT_LIGHT, f"face {face_id!r} belongs to no traffic light"
      )
    if len(face_id) > ZARR_ID_CHARS:
      problem(
          FACE_ID_TOO_LONG,
          f"face {face_id!r} has more than {ZARR_ID_CHARS} "
          "characters: it cannot match a zarr <U16 face_id",
      )
  return lights


def _ref(gid) -> str:
  return gid.id.decode("utf-8", "replace")


def _build_road_map(
    parsed: _Parsed, ecef_to_world: np.ndarray, problem: _ProblemLog
) -> rm.RoadMap:
  lights = _build_lights(parsed, problem)
  lane_ids = list(parsed.lanes)
  lane_world = _to_world_xy(
      [parsed.lane_geometry[i] for i in lane_ids], ecef_to_world
  )
  cw_ids = list(parsed.crosswalk_geometry)
  cw_world = _to_world_xy(
      [parsed.crosswalk_geometry[i] for i in cw_ids], ecef_to_world
  )
  face_groups: dict[str, rm.TrafficLight] = {}
  lanes = []
  for lane_id, (left, right) in zip(lane_ids, lane_world):
    message = parsed.lanes[lane_id]
    successors = []
    for ahead in map(_ref, message.lanes_ahead):
      if ahead in parsed.lanes:
        successors.append(ahead)
      else:
        problem(
            LANE_MISSING_SUCCESSOR,
            f"lane {lane_id!r} lanes_ahead names "
            f"{ahead!r}, which is not a lane of the map",
        )
    neighbours = []
    for side in ("adjacent_lane_change_left", "adjacent_lane_change_right"):
      other = _ref(getattr(message, side))
      if other and other not in parsed.lanes:  # an empty id: no lane change
        problem(
            LANE_MISSING_NEIGHBOUR,
            f"lane {lane_id!r} {side} names "
            f"{other!r}, which is not a lane of the map",
        )
        other = ""
      neighbours.append(other or None)
    light_ids = _lane_lights(
        lane_id,
        [_ref(c) for c in message.traffic_controls],
        parsed,
        lights,
        face_groups,
        problem,
    )
    lanes.append(
        rm.Lane(
            id=lane_id,
            left=left,
            right=right,
            successors=tuple(successors),
            left_neighbour=neighbours[0],
            right_neighbour=neighbours[1],
            light_ids=light_ids,
        )
    )
  crosswalks = [
      rm.Crosswalk(id=i, polygon=polygon)
      for i, (polygon,) in zip(cw_ids, cw_world)
  ]
  return rm.RoadMap(
      lanes=lanes,
      crosswalks=crosswalks,
      lights=list(lights.values()) + list(face_groups.values()),
  )


# ------------------------------------------------------------------ the reader


def read_semantic_map_bytes(
    data: bytes,
    world_to_ecef: np.ndarray,
    *,
    source: str = "<bytes>",
    strict: bool = False,
) -> tuple[rm.RoadMap, MapReadStats]:
  """Parses `semantic_map.pb` bytes into a world-frame `RoadMap`.

  What is read:

  * Lanes: left/right boundaries as vertex deltas in centimetres in the lane's
    `GeoFrame` (the first delta is the first vertex; the rest are differences,
    so vertices are cumulative sums), successors (`lanes_ahead`), lane-change
    neighbours and `traffic_controls`.
  * Crosswalks: traffic control elements of the `pedestrian_crosswalk` kind,
    whose points (same delta encoding) form a polygon.
  * Traffic lights: `traffic_light` elements list their faces (`face_states`);
    faces are elements of a `signal_*` kind whose name gives the colour (arrow,
    u-turn and flashing faces map to their colour).

  Where this differs from l5kit's reader (all on purpose, none changes a map
  whose frames have bearing 0 and no altitude and whose lanes name a light and
  its faces): the frame's bearing and altitude are applied as the schema
  comments describe (l5kit ignores both); flashing and u-turn faces count as
  faces of their colour; a lane naming faces but no light is coloured by them
  (l5kit: no light) and one naming a light but none of its faces by all of the
  light's faces (l5kit: always unknown).

  Bad input: a file that is not a `MapFragment` raises `ValueError` naming it. A
  broken element (no id, no geo frame, too few vertices) is skipped and a
  dangling reference dropped; both are counted in `MapReadStats` (with the first
  element ids), logged as one warning, and raise instead with `strict=True`.

  Args:
    data: the file's bytes.
    world_to_ecef: (4, 4) the dataset's world -> ECEF matrix (meta.json).
    source: name used in errors and stats.
    strict: raise on the first broken element or dangling reference instead of
      skipping and counting it.

  Returns:
    (the map, what was read and skipped).
  """
  ecef_to_world = geodetic.ecef_to_world_matrix(world_to_ecef, source)
  fragment = parse_fragment(data, source)
  stats = MapReadStats(source=source)
  problem = _ProblemLog(stats, strict)
  parsed = _sort_elements(fragment, source, problem, stats)
  road_map = _build_road_map(parsed, ecef_to_world, problem)
  groups = sum(l.id.startswith(FACE_GROUP_PREFIX) for l in road_map.lights)
  stats.kept = {
      "lanes": len(road_map.lanes),
      "crosswalks": len(road_map.crosswalks),
      "traffic_lights": len(road_map.lights) - groups,
      "face_groups": groups,
  }
  return road_map, stats


def read_semantic_map(
    pb_path: str,
    meta_path: str,
    *,
    return_stats: bool = False,
    strict: bool = False,
):
  """Reads an L5 `semantic_map.pb` into a world-frame `RoadMap`.

  Parsing is fast enough not to need a cache (about 1 s for 8,000 lanes; a
  `road_map.json` of the same map takes longer to load): see
  `benchmarks/bench_semantic_map.py`.

  Args:
    pb_path: the `semantic_map.pb` file.
    meta_path: the dataset's `meta.json` (gives `world_to_ecef`).
    return_stats: also return the `MapReadStats`.
    strict: raise on the first broken element or dangling reference.

  Returns:
    the `RoadMap`, or (`RoadMap`, `MapReadStats`) with return_stats. A summary is
    logged, as a warning when elements were skipped or the map has no lanes.
  """
  world_to_ecef = geodetic.load_world_to_ecef(meta_path)
  with open(pb_path, "rb") as f:
    data = f.read()
  road_map, stats = read_semantic_map_bytes(
      data, world_to_ecef, source=pb_path, strict=strict
  )
  if stats.problems or not road_map.lanes:
    logging.warning("%s", stats.summary())
  else:
    logging.info("%s", stats.summary())
  return (road_map, stats) if return_stats else road_map


# ------------------------------------------------------------------ the writer


@dataclasses.dataclass(frozen=True)
class GeoFrame:
  """A local geodetic frame as the map stores it (see `geodetic`).

  Latitude and longitude are stored to 1e-7 deg, altitude to 1 cm; None
  leaves the altitude unset (the frame sits on the ellipsoid).
  """

  lat_deg: float
  lng_deg: float
  alt_m: float | None = None
  bearing_deg: float = 0.0


def _set_geo_frame(message, frame: GeoFrame) -> None:
  message.origin.lat_e7 = int(round(frame.lat_deg * 1e7))
  message.origin.lng_e7 = int(round(frame.lng_deg * 1e7))
  if frame.alt_m is not None:
    message.origin.altitude_cm = int(round(frame.alt_m * 100.0))
  message.bearing_degrees = frame.bearing_deg


def _deltas_cm(points_m: np.ndarray) -> tuple[list[int], list[int]]:
  """(n, 2) local points [m] -> x, y delta lists [cm] of the points rounded to cm."""
  cm = np.round(np.asarray(points_m, np.float64) * 100.0).astype(np.int64)
  deltas = np.diff(cm, axis=0, prepend=np.zeros((1, 2), np.int64))
  return deltas[:, 0].tolist(), deltas[:, 1].tolist()


def fragment_from_road_map(
    local_map: rm.RoadMap,
    frame: GeoFrame,
    *,
    element_frames: Mapping[str, GeoFrame] | None = None,
    face_kinds: Mapping[str, str] | None = None,
    lane_controls: Mapping[str, Sequence[str]] | None = None,
    name: str = "",
):
  """A `MapFragment` message holding `local_map` (for tests and benchmarks).

  Args:
    local_map: a RoadMap whose coordinates are metres in the local frame of each
      element (rounded to cm when written).
    frame: geo frame of every element not in `element_frames`.
    element_frames: element id -> its own geo frame.
    face_kinds: face id -> `FACE_KINDS` member (default `signal_<colour>_face`).
    lane_controls: lane id -> the ids its `traffic_controls` name (default: its
      lights followed by all their faces, as the real map does).
    name: the fragment's name.

  Returns:
    a `MapFragment` message: lanes, crosswalks, lights, then faces.
  """
  element_frames = element_frames or {}
  face_kinds = face_kinds or {}
  lane_controls = lane_controls or {}
  lights = local_map.light_by_id()
  fragment = MapFragment(name=name)

  def add(element_id):
    element = fragment.elements.add()
    element.id.id = element_id.encode("utf-8")
    return element.element

  for lane in local_map.lanes:
    message = add(lane.id).lane
    _set_geo_frame(message.geo_frame, element_frames.get(lane.id, frame))
    for side, points in (
        ("left_boundary", lane.left),
        ("right_boundary", lane.right),
    ):
      x, y = _deltas_cm(points)
      getattr(message, side).vertex_deltas_x_cm.extend(x)
      getattr(message, side).vertex_deltas_y_cm.extend(y)
    message.lanes_ahead.extend(GlobalId(id=s.encode()) for s in lane.successors)
    if lane.left_neighbour:
      message.adjacent_lane_change_left.id = lane.left_neighbour.encode()
    if lane.right_neighbour:
      message.adjacent_lane_change_right.id = lane.right_neighbour.encode()
    controls = lane_controls.get(lane.id)
    if controls is None:
      controls = list(lane.light_ids) + [
          f
          for l in lane.light_ids
          if l in lights
          for f in lights[l].face_colours
      ]
    message.traffic_controls.extend(GlobalId(id=c.encode()) for c in controls)
  for crosswalk in local_map.crosswalks:
    control = add(crosswalk.id).traffic_control_element
    _set_geo_frame(control.geo_frame, element_frames.get(crosswalk.id, frame))
    control.pedestrian_crosswalk.SetInParent()
    x, y = _deltas_cm(crosswalk.polygon)
    control.points_x_deltas_cm.extend(x)
    control.points_y_deltas_cm.extend(y)
  face_colours = {}
  for light in local_map.lights:
    control = add(light.id).traffic_control_element
    _set_geo_frame(control.geo_frame, element_frames.get(light.id, frame))
    control.traffic_light.face_states.extend(
        GlobalId(id=f.encode()) for f in light.face_colours
    )
    face_colours.update(light.face_colours)
  for face_id, colour in face_colours.items():
    kind = face_kinds.get(face_id, f"signal_{colour}_face")
    if kind not in FACE_KINDS:
      raise ValueError(f"face {face_id!r}: unknown face kind {kind!r}")
    control = add(face_id).traffic_control_element
    _set_geo_frame(control.geo_frame, element_frames.get(face_id, frame))
    getattr(control, kind).SetInParent()
  return fragment


def write_semantic_map(
    local_map: rm.RoadMap, path: str, frame: GeoFrame, **options
) -> None:
  """Writes `fragment_from_road_map(local_map, frame, **options)` to `path`."""
  data = fragment_from_road_map(local_map, frame, **options).SerializeToString()
  tmp = f"{path}.tmp"
  with open(tmp, "wb") as f:
    f.write(data)
  os.replace(tmp, path)
