"""The project's map model: lanes, crosswalks and traffic lights in world frame.

Both map sources produce a `RoadMap`: the synthetic world writes it as
`road_map.json` beside its zarr, and the real L5 `semantic_map.pb` is converted to
it. Everything downstream (scene records, samples, rasters) sees only the padded
`structs.MapPolylines` that `map_chunks` cuts from it. This module imports no
JAX: the synthetic generator writes its map through it.

Coordinates are world-frame metres (float64 on the host). A lane is given by its
left and right boundaries, each a polyline in driving direction.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Sequence

import numpy as np

from avplan_jax.data import conventions

ROAD_MAP_FILE = "road_map.json"

LIGHT_COLOURS = ("red", "yellow", "green")
_COLOUR_STATE = {
    "green": conventions.LaneLightState.GREEN,
    "yellow": conventions.LaneLightState.YELLOW,
    "red": conventions.LaneLightState.RED,
}
# When several faces of one lane's lights are lit, the most restrictive wins.
_STATE_PRIORITY = (
    conventions.LaneLightState.RED,
    conventions.LaneLightState.YELLOW,
    conventions.LaneLightState.GREEN,
)


@dataclasses.dataclass
class Lane:
  """A lane: boundaries (n, 2) and (m, 2) world [m], connectivity, controls."""

  id: str
  left: np.ndarray
  right: np.ndarray
  successors: tuple[str, ...] = ()
  left_neighbour: str | None = None
  right_neighbour: str | None = None
  light_ids: tuple[str, ...] = ()  # traffic lights controlling the lane


@dataclasses.dataclass
class Crosswalk:
  id: str
  polygon: np.ndarray  # (k, 2) world [m]


@dataclasses.dataclass
class TrafficLight:
  id: str
  face_colours: dict[str, str]  # face id -> "red" | "yellow" | "green"


@dataclasses.dataclass
class RoadMap:
  lanes: list[Lane]
  crosswalks: list[Crosswalk]
  lights: list[TrafficLight]

  def light_by_id(self) -> dict[str, TrafficLight]:
    return {light.id: light for light in self.lights}


def empty_road_map() -> RoadMap:
  return RoadMap(lanes=[], crosswalks=[], lights=[])


# --------------------------------------------------------------------------- I/O


def save_road_map(road_map: RoadMap, path: str) -> None:
  """Writes `road_map` as JSON, atomically (temporary file, then rename)."""
  payload = {
      "lanes": [
          {
              "id": lane.id,
              "left": np.asarray(lane.left).tolist(),
              "right": np.asarray(lane.right).tolist(),
              "successors": list(lane.successors),
              "left_neighbour": lane.left_neighbour,
              "right_neighbour": lane.right_neighbour,
              "light_ids": list(lane.light_ids),
          }
          for lane in road_map.lanes
      ],
      "crosswalks": [
          {"id": c.id, "polygon": np.asarray(c.polygon).tolist()}
          for c in road_map.crosswalks
      ],
      "lights": [
          {"id": l.id, "face_colours": dict(l.face_colours)}
          for l in road_map.lights
      ],
  }
  tmp = path + ".tmp"
  with open(tmp, "w") as f:
    # dumps, not dump: the same text, from json's C encoder (dump streams
    # through the pure-Python one, ~3x slower on a city's polylines).
    f.write(json.dumps(payload))
  os.replace(tmp, path)


def _polyline(value, path, where) -> np.ndarray:
  array = np.asarray(value, np.float64)
  if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 2:
    raise ValueError(
        f"{path}: {where} must be a list of >= 2 (x, y) points, "
        f"got shape {array.shape}"
    )
  if not np.isfinite(array).all():
    raise ValueError(f"{path}: {where} has non-finite coordinates")
  return array


def load_road_map(path: str) -> RoadMap:
  """Reads a `road_map.json`; errors name the file and the element."""
  with open(path) as f:
    try:
      payload = json.load(f)
    except json.JSONDecodeError as e:
      raise ValueError(f"{path}: not a road map JSON file ({e})") from e
  for key in ("lanes", "crosswalks", "lights"):
    if key not in payload:
      raise ValueError(f"{path}: missing field {key!r}")
  lanes = [
      Lane(
          id=l["id"],
          left=_polyline(l["left"], path, f"lane {l['id']} left"),
          right=_polyline(l["right"], path, f"lane {l['id']} right"),
          successors=tuple(l["successors"]),
          left_neighbour=l["left_neighbour"],
          right_neighbour=l["right_neighbour"],
          light_ids=tuple(l["light_ids"]),
      )
      for l in payload["lanes"]
  ]
  crosswalks = [
      Crosswalk(
          id=c["id"],
          polygon=_polyline(c["polygon"], path, f"crosswalk {c['id']}"),
      )
      for c in payload["crosswalks"]
  ]
  lights = [
      TrafficLight(id=l["id"], face_colours=dict(l["face_colours"]))
      for l in payload["lights"]
  ]
  return RoadMap(lanes=lanes, crosswalks=crosswalks, lights=lights)


def lane_states(
    road_map: RoadMap,
    chunk_lights: Sequence[tuple[str, ...]],
    active_faces: Sequence[set[str]],
) -> np.ndarray:
  """Per-frame `LaneLightState` of each chunk from the lit faces of each frame.

  Args:
    road_map: the map (gives each light's faces and their colours).
    chunk_lights: (L,) light ids controlling each chunk.
    active_faces: (F,) set of face ids reported ACTIVE at each frame.

  Returns:
    (F, L) int32: NO_LIGHT for uncontrolled chunks; the most restrictive colour
    among the lit faces of the chunk's lights; UNKNOWN if none is lit.
  """
  lights = road_map.light_by_id()
  states = np.zeros((len(active_faces), len(chunk_lights)), np.int32)
  for slot, ids in enumerate(chunk_lights):
    if not ids:
      continue
    faces = {}
    for light_id in ids:
      if light_id in lights:
        faces.update(lights[light_id].face_colours)
    for frame, lit in enumerate(active_faces):
      found = {_COLOUR_STATE[faces[f]] for f in lit if f in faces}
      state = next(
          (s for s in _STATE_PRIORITY if s in found),
          conventions.LaneLightState.UNKNOWN,
      )
      states[frame, slot] = state
  return states
