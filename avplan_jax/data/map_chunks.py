"""The road map cut for scene records: lane chunks and the padded map of a scene.

`chunk_lanes` cuts every lane of a `road_map.RoadMap` into chunks of P points
once per dataset, with a spatial index; `scene_map` keeps the chunks and
crosswalks near one scene's ego path as the padded `structs.MapPolylines` that
every later stage sees. Kept apart from `road_map` (the map model and its
file), which imports no JAX so that the synthetic generator does not either.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import spatial

from avplan_jax.data import structs
from avplan_jax.data.road_map import RoadMap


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
