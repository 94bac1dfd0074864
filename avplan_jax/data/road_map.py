"""The project's map model: lanes, crosswalks and traffic lights in world frame.

Both map sources produce a `RoadMap`: the synthetic world writes it as
`road_map.json` beside its zarr, and the real L5 `semantic_map.pb` is converted to
it. Everything downstream (scene records, samples, rasters) sees only the padded
`structs.MapPolylines` cut from it here.

Coordinates are world-frame metres (float64 on the host). A lane is given by its
left and right boundaries, each a polyline in driving direction.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Sequence

import numpy as np
from scipy import spatial

from avplan_jax.data import structs

ROAD_MAP_FILE = "road_map.json"

LIGHT_COLOURS = ("red", "yellow", "green")
_COLOUR_STATE = {
    "green": structs.LaneLightState.GREEN,
    "yellow": structs.LaneLightState.YELLOW,
    "red": structs.LaneLightState.RED,
}
# When several faces of one lane's lights are lit, the most restrictive wins.
_STATE_PRIORITY = (
    structs.LaneLightState.RED,
    structs.LaneLightState.YELLOW,
    structs.LaneLightState.GREEN,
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


# ----------------------------------------------------------------- chunked lanes


def _resample(polyline: np.ndarray, num: int) -> np.ndarray:
  """(n, 2) polyline -> (num, 2) points equally spaced by arc length."""
  seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
  arc = np.concatenate([[0.0], np.cumsum(seg)])
  if arc[-1] <= 0.0:
    return np.repeat(polyline[:1], num, axis=0)
  targets = np.linspace(0.0, arc[-1], num)
  return np.stack(
      [np.interp(targets, arc, polyline[:, i]) for i in range(2)], -1
  )


@dataclasses.dataclass
class LaneChunks:
  """Every lane cut into pieces of `points` points, with a spatial index.

  Attributes:
    left, right: (K, P, 2) world [m] boundary points of each chunk.
    lane_index: (K,) index into `RoadMap.lanes` of each chunk's lane.
    centre: (K, 2) chunk centre, radius: (K,) max distance of a point to it.
    tree: cKDTree over `centre`.
  """

  left: np.ndarray
  right: np.ndarray
  lane_index: np.ndarray
  centre: np.ndarray
  radius: np.ndarray
  tree: spatial.cKDTree


def chunk_lanes(
    road_map: RoadMap, points: int, spacing_m: float = 2.0
) -> LaneChunks:
  """Resamples each lane to ~`spacing_m` and cuts it into chunks of `points`."""
  lefts, rights, owners = [], [], []
  step = points - 1  # consecutive chunks share an end point: no gaps in rasters
  for index, lane in enumerate(road_map.lanes):
    length = max(
        np.linalg.norm(np.diff(lane.left, axis=0), axis=1).sum(),
        np.linalg.norm(np.diff(lane.right, axis=0), axis=1).sum(),
    )
    num = max(2, int(np.ceil(length / spacing_m)) + 1)
    num = 1 + step * int(np.ceil((num - 1) / step))  # whole number of chunks
    left, right = _resample(lane.left, num), _resample(lane.right, num)
    for start in range(0, num - 1, step):
      lefts.append(left[start : start + points])
      rights.append(right[start : start + points])
      owners.append(index)
  if not lefts:
    empty = np.zeros((0, points, 2))
    return LaneChunks(
        empty,
        empty,
        np.zeros((0,), np.int64),
        np.zeros((0, 2)),
        np.zeros((0,)),
        spatial.cKDTree(np.zeros((0, 2))),
    )
  left, right = np.stack(lefts), np.stack(rights)
  both = np.concatenate([left, right], axis=1)
  centre = both.mean(axis=1)
  radius = np.linalg.norm(both - centre[:, None], axis=-1).max(axis=1)
  return LaneChunks(
      left, right, np.asarray(owners), centre, radius, spatial.cKDTree(centre)
  )


def chunks_near(
    chunks: LaneChunks, points_xy: np.ndarray, radius_m: float
) -> np.ndarray:
  """Indices of chunks with any point within ~radius_m of any of points_xy (n, 2).

  A chunk qualifies when its centre is within radius_m + its own radius, so the
  answer is a superset of the exact one; distances are refined by the caller.
  """
  if len(chunks.centre) == 0 or len(points_xy) == 0:
    return np.zeros((0,), np.int64)
  reach = radius_m + chunks.radius.max()
  hits = chunks.tree.query_ball_point(points_xy, reach)
  return np.unique(np.concatenate([np.asarray(h, np.int64) for h in hits]))


def _polygon_distance(points_xy: np.ndarray, polygon: np.ndarray) -> float:
  return float(
      np.linalg.norm(points_xy[:, None] - polygon[None], axis=-1).min()
  )


def scene_map(
    road_map: RoadMap,
    chunks: LaneChunks,
    ego_path_xy: np.ndarray,
    origin: np.ndarray,
    max_lanes: int,
    max_crosswalks: int,
    crosswalk_points: int,
    radius_m: float = 120.0,
) -> tuple[structs.MapPolylines, list[tuple[str, ...]], dict]:
  """The map around a scene's ego path, padded, in the scene frame.

  Args:
    road_map: the dataset's map.
    chunks: `chunk_lanes(road_map, P)`.
    ego_path_xy: (F, 2) world ego positions of the scene.
    origin: (2,) world origin of the scene frame.
    max_lanes, max_crosswalks, crosswalk_points: padded sizes L, C, Q.
    radius_m: elements farther than this from every ego position are left out.

  Returns:
    (MapPolylines with L chunks of P points, the light ids controlling each kept
    chunk (L entries, () for padding), counts {"lanes_dropped",
    "crosswalks_dropped"} of elements within radius_m that did not fit).
  """
  points = chunks.left.shape[1]
  path = np.asarray(ego_path_xy, np.float64)[::5]  # 0.5 s apart is dense enough
  near = chunks_near(chunks, path, radius_m)
  distance = np.array(
      [
          np.linalg.norm(
              path[:, None] - (0.5 * (chunks.left[k] + chunks.right[k]))[None],
              axis=-1,
          ).min()
          for k in near
      ]
  )
  near, distance = near[distance <= radius_m], distance[distance <= radius_m]
  order = near[np.argsort(distance, kind="stable")]
  kept = order[:max_lanes]

  left = np.zeros((max_lanes, points, 2), np.float32)
  right = np.zeros((max_lanes, points, 2), np.float32)
  valid = np.zeros((max_lanes, points), bool)
  lights: list[tuple[str, ...]] = [()] * max_lanes
  for slot, k in enumerate(kept):
    left[slot] = chunks.left[k] - origin
    right[slot] = chunks.right[k] - origin
    valid[slot] = True
    lights[slot] = tuple(road_map.lanes[chunks.lane_index[k]].light_ids)

  cw = np.zeros((max_crosswalks, crosswalk_points, 2), np.float32)
  cw_valid = np.zeros((max_crosswalks, crosswalk_points), bool)
  cw_near = [
      (d, c)
      for c in road_map.crosswalks
      if (d := _polygon_distance(path, c.polygon)) <= radius_m
  ]
  cw_near.sort(key=lambda dc: dc[0])
  for slot, (_, c) in enumerate(cw_near[:max_crosswalks]):
    polygon = c.polygon[:crosswalk_points]
    cw[slot, : len(polygon)] = polygon - origin
    cw_valid[slot, : len(polygon)] = True

  polylines = structs.MapPolylines(
      lane_left=left,
      lane_right=right,
      lane_valid=valid,
      lane_state=np.zeros((max_lanes,), np.int32),
      crosswalk=cw,
      crosswalk_valid=cw_valid,
  )
  dropped = {
      "lanes_dropped": max(0, len(order) - max_lanes),
      "crosswalks_dropped": max(0, len(cw_near) - max_crosswalks),
  }
  return polylines, lights, dropped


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
          structs.LaneLightState.UNKNOWN,
      )
      states[frame, slot] = state
  return states
