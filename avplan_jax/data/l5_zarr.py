"""Reads Lyft Level 5 zarr datasets into padded `structs.SceneLog`s.

Library: zarr-python 2.18 (`zarr>=2.18,<3` is pinned in setup.py): zarr-python 3
refuses the structured (record) dtypes of these format-2 stores, and tensorstore
cannot read their `<U16` fields.

Reading is lazy and per scene: opening a dataset reads only the (small) scenes
array; `read_raw_scene(i)` reads the frames of scene i, then exactly the agent and
traffic-light-face rows those frames own, so one scene of a large dataset costs
one scene's worth of chunks.

Bad input raises `L5FormatError` naming the path, the array and the offending
value, or is skipped or flagged and counted: the list is in
`L5ZarrDataset.read_scene`.
"""

from __future__ import annotations

import dataclasses
import json
import os

from absl import logging
import numpy as np
import zarr

from avplan_jax.data import l5_checks
from avplan_jax.data import l5_format
from avplan_jax.data import l5_store
from avplan_jax.data import map_chunks
from avplan_jax.data import road_map as rm
from avplan_jax.data import structs

# Frames whose timestamps differ by more than this from 0.1 s are counted as gaps.
_TIMESTAMP_TOLERANCE_NS = l5_format.TIMESTAMP_STEP_NS // 2
_INT32_MAX = np.iinfo(np.int32).max


L5FormatError = l5_format.L5FormatError
DamagedChunkError = l5_store.DamagedChunkError


@dataclasses.dataclass(frozen=True)
class SceneReadOptions:
  """Padded sizes and filters of scene records (the `config.data` fields).

  No defaults: `configs/base.py` is the one place that states the values;
  build it with `from_config`.
  """

  max_scene_frames: int  # F
  max_scene_agents: int  # A
  max_scene_lanes: int  # L
  lane_points: int  # P
  max_crosswalks: int  # C
  crosswalk_points: int  # Q
  label_threshold: float
  history_frames: int
  future_frames: int

  def __post_init__(self):
    for name in (
        "max_scene_frames",
        "max_scene_agents",
        "max_scene_lanes",
        "max_crosswalks",
        "crosswalk_points",
    ):
      if getattr(self, name) < 1:
        raise ValueError(
            f"config.data.{name} must be >= 1, got " f"{getattr(self, name)}"
        )
    if self.lane_points < 2:
      raise ValueError(
          f"config.data.lane_points must be >= 2, got " f"{self.lane_points}"
      )
    if not 0.0 <= self.label_threshold < 1.0:
      raise ValueError(
          f"config.data.label_threshold must be in [0, 1), got "
          f"{self.label_threshold}"
      )

  @classmethod
  def from_config(cls, data_config) -> "SceneReadOptions":
    return cls(
        **{
            field.name: data_config[field.name]
            for field in dataclasses.fields(cls)
        }
    )

  @property
  def min_scene_frames(self) -> int:
    """Frames a scene needs for one sample with full history and future."""
    return self.history_frames + 1 + self.future_frames


@dataclasses.dataclass(frozen=True)
class RawScene:
  """The raw records of one scene, as stored, with each row's frame.

  Attributes:
    index: the scene's index in its dataset.
    frames: (F,) `l5_format.FRAME_DTYPE` records (after truncation).
    agents: (R,) `l5_format.AGENT_DTYPE` records owned by those frames.
    faces: (K,) `l5_format.TL_FACE_DTYPE` records owned by those frames.
    agent_frame: (R,) int64 frame (0..F-1) of each agent row.
    face_frame: (K,) int64 frame of each face row.
    frames_truncated: frames of the stored scene past F, not read.
  """

  index: int
  frames: np.ndarray
  agents: np.ndarray
  faces: np.ndarray
  agent_frame: np.ndarray
  face_frame: np.ndarray
  frames_truncated: int

  @property
  def num_frames(self) -> int:
    return len(self.frames)


# ------------------------------------------------------------------ validation


def check_dtype(array_name: str, found: np.dtype, path: str) -> None:
  """Raises `L5FormatError` unless `found` equals the l5_format dtype of the array.

  The message names the first differing field with its expected and found dtype.
  """
  expected = l5_format.ARRAY_DTYPES[array_name]
  if found == expected:
    return
  found_fields = found.fields or {}
  for field, (want, _) in expected.fields.items():
    if field not in found_fields:
      raise L5FormatError(
          f"{path}: array {array_name!r} has no field {field!r} "
          f"(expected dtype {want}, found dtype {found})"
      )
    got = found_fields[field][0]
    if got != want:
      raise L5FormatError(
          f"{path}: array {array_name!r} field {field!r}: "
          f"expected dtype {want}, found {got}"
      )
  extra = sorted(set(found_fields) - set(expected.fields))
  raise L5FormatError(
      f"{path}: array {array_name!r}: expected dtype {expected}, "
      f"found {found} (unexpected fields {extra})"
  )


def check_intervals(
    intervals: np.ndarray,
    upper: int,
    *,
    path: str,
    field: str,
    owner: str,
    first_owner: int = 0,
    cover: bool = False,
    allow_empty: bool = True,
) -> None:
  """Checks half-open index intervals: ordered, contiguous, within [0, upper].

  Args:
    intervals: (n, 2) int [start, end) per owner row.
    upper: length of the array the intervals index.
    path, field: named in errors.
    owner: what owns the intervals ("scene", "frame"), named in errors.
    first_owner: index of the first owner, so errors give dataset indices.
    cover: also require the intervals to start at 0 and end at `upper`.
    allow_empty: whether start == end is allowed.

  Raises:
    L5FormatError naming the first offending owner index and its values.
  """
  start, end = intervals[:, 0], intervals[:, 1]

  def fail(row, why):
    raise L5FormatError(
        f"{path}: {owner} {first_owner + row} {field} "
        f"[{start[row]}, {end[row]}) {why}"
    )

  bad = np.flatnonzero((end < start) | ((end == start) & (not allow_empty)))
  if bad.size:
    fail(
        bad[0],
        "is empty" if end[bad[0]] == start[bad[0]] else "has end < start",
    )
  bad = np.flatnonzero((start < 0) | (end > upper))
  if bad.size:
    fail(bad[0], f"is outside [0, {upper}]")
  gaps = np.flatnonzero(start[1:] != end[:-1])
  if gaps.size:
    fail(
        gaps[0] + 1,
        f"does not start where {owner} {first_owner + gaps[0]} ends "
        f"({end[gaps[0]]}); intervals must be contiguous",
    )
  if cover and len(intervals) and (start[0] != 0 or end[-1] != upper):
    raise L5FormatError(
        f"{path}: {field} intervals cover [{start[0]}, {end[-1]}) "
        f"but the indexed array has {upper} rows"
    )


def open_checked_group(path: str) -> zarr.Group:
  """The zarr group at `path`, read through `l5_store.CheckedStore`."""
  if not os.path.exists(path):
    raise FileNotFoundError(f"{path}: no such dataset")
  if not os.path.isfile(os.path.join(path, ".zgroup")):
    raise L5FormatError(
        f"{path}: not an L5 dataset (no zarr group: .zgroup " f"missing)"
    )
  try:
    return zarr.open_group(store=l5_store.CheckedStore(path), mode="r")
  except (
      ValueError,
      json.JSONDecodeError,
      zarr.errors.GroupNotFoundError,
      zarr.errors.MetadataError,
  ) as e:
    raise L5FormatError(f"{path}: not a readable zarr group ({e})") from e


def open_l5_array(group: zarr.Group, name: str, path: str) -> zarr.Array:
  """Array `name` of an L5 group, checked: present, 1-D, the l5_format dtype."""
  try:
    array = group[name]
  except KeyError:
    raise L5FormatError(
        f"{path}: missing array {name!r} (no {name}/.zarray; found "
        f"{sorted(group.array_keys())})"
    ) from None
  except (ValueError, json.JSONDecodeError, zarr.errors.MetadataError) as e:
    raise L5FormatError(
        f"{path}: array {name!r} has unreadable metadata " f"({e})"
    ) from e
  if not isinstance(array, zarr.Array) or array.ndim != 1:
    raise L5FormatError(
        f"{path}: {name!r} must be a 1-D array, found "
        f"{type(array).__name__} {getattr(array, 'shape', '')}"
    )
  check_dtype(name, array.dtype, path)
  return array


def open_l5_group(path: str) -> dict[str, zarr.Array]:
  """Opens the four L5 arrays of the zarr group at `path`, checking their dtypes.

  The arrays read through `l5_store.CheckedStore`: a chunk is checked against
  its header before zarr decodes it.

  Returns:
    {array name: zarr.Array} for the names of `l5_format.ARRAY_DTYPES`.
  """
  group = open_checked_group(path)
  return {
      name: open_l5_array(group, name, path) for name in l5_format.ARRAY_DTYPES
  }


def read_rows(
    array: zarr.Array, start: int, stop: int, path: str
) -> np.ndarray:
  """Rows [start, stop) of a 1-D zarr array, chunk by chunk, naming broken chunks.

  The array's store (`open_l5_group`'s `l5_store.CheckedStore`) refuses missing
  chunks and chunks whose size contradicts their header before zarr decodes
  them; a decode error of the rest (changed bytes inside a chunk) is re-raised
  here as the same `DamagedChunkError`, naming the array and the chunk.
  """
  if stop <= start:
    return np.zeros((0,), array.dtype)
  size = array.chunks[0]
  pieces = []
  for chunk in range(start // size, (stop - 1) // size + 1):
    low, high = max(start, chunk * size), min(stop, (chunk + 1) * size)
    try:
      pieces.append(array[low:high])
    except DamagedChunkError:
      raise
    except (RuntimeError, ValueError, OSError) as e:
      raise DamagedChunkError(
          path,
          array.path,
          f"{array.path}/{chunk}",
          f"rows {chunk * size}..{min((chunk + 1) * size, array.shape[0]) - 1}",
          f"is truncated or corrupt ({type(e).__name__}: {e})",
      ) from e
  return np.concatenate(pieces)


# ------------------------------------------------------------ per-row analysis


def ego_poses(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """World ego pose of frames (F,) -> (xy (F, 2) float64, yaw (F,) float64)."""
  rotation = frames["ego_rotation"]
  yaw = np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0])
  return frames["ego_translation"][:, :2], yaw


def label_passes(
    label_probabilities: np.ndarray, threshold: float
) -> np.ndarray:
  """(..., 17) probabilities -> (...) bool: P(CAR..ANIMAL) > threshold."""
  return label_probabilities[..., structs.L5_KEPT_LABELS].sum(-1) > threshold


def filter_agent_rows(
    agents: np.ndarray, threshold: float
) -> tuple[np.ndarray, dict[str, int]]:
  """Which agent rows (R,) become observations, and why the others do not.

  Returns:
    (kept (R,) bool, counts {"rows_nonfinite", "rows_bad_extent",
    "rows_below_threshold"}); each skipped row is counted once, in that order.
  """
  finite = (
      np.isfinite(agents["centroid"]).all(-1)
      & np.isfinite(agents["yaw"])
      & np.isfinite(agents["velocity"]).all(-1)
      & np.isfinite(agents["extent"]).all(-1)
      & np.isfinite(agents["label_probabilities"]).all(-1)
  )
  extent_ok = (agents["extent"][:, 0] > 0) & (agents["extent"][:, 1] > 0)
  labelled = label_passes(agents["label_probabilities"], threshold)
  counts = {
      "rows_nonfinite": int((~finite).sum()),
      "rows_bad_extent": int((finite & ~extent_ok).sum()),
      "rows_below_threshold": int((finite & extent_ok & ~labelled).sum()),
  }
  return finite & extent_ok & labelled, counts


def first_of_each_track_frame(
    frame: np.ndarray, track_id: np.ndarray
) -> np.ndarray:
  """(R,) bool: the row is the first one of its (frame, track id) pair."""
  key = frame.astype(np.int64) * (_INT32_MAX + 1) + track_id.astype(np.int64)
  first = np.zeros(key.shape, bool)
  first[np.unique(key, return_index=True)[1]] = True
  return first


def select_tracks(
    track_id: np.ndarray, distance: np.ndarray, max_tracks: int
) -> tuple[np.ndarray, int]:
  """The tracks that come nearest to the ego, at most `max_tracks` of them.

  Args:
    track_id: (R,) track id of each observation.
    distance: (R,) distance of each observation to the ego at its frame [m].
    max_tracks: A.

  Returns:
    (kept track ids in ascending order (<= A,), number of tracks dropped).
  """
  ids, inverse = np.unique(track_id, return_inverse=True)
  if len(ids) <= max_tracks:
    return ids, 0
  closest = np.full(len(ids), np.inf)
  np.minimum.at(closest, inverse, distance)
  order = np.lexsort((ids, closest))  # nearest first, ties by id
  return np.sort(ids[order[:max_tracks]]), len(ids) - max_tracks


def active_faces_per_frame(
    faces: np.ndarray, face_frame: np.ndarray, num_frames: int
) -> list[set[str]]:
  """(num_frames,) sets of the face ids reported ACTIVE at each frame."""
  active = faces["traffic_light_face_status"][:, l5_format.FACE_ACTIVE] > 0.5
  sets: list[set[str]] = [set() for _ in range(num_frames)]
  for frame, face_id in zip(face_frame[active], faces["face_id"][active]):
    sets[frame].add(str(face_id))
  return sets


def count_timestamp_gaps(frames: np.ndarray) -> int:
  """Consecutive frames whose timestamps are not 0.1 +- 0.05 s apart."""
  step = np.diff(frames["timestamp"])
  return int(
      (
          np.abs(step - l5_format.TIMESTAMP_STEP_NS) > _TIMESTAMP_TOLERANCE_NS
      ).sum()
  )


# ------------------------------------------------------------- scene records


def _padded(values: np.ndarray, shape: tuple[int, ...], dtype) -> np.ndarray:
  """`values` written into the leading corner of a zero array of `shape`."""
  out = np.zeros(shape, dtype)
  out[tuple(slice(0, n) for n in values.shape)] = values
  return out


def _agent_tracks(
    raw: RawScene,
    ego_xy: np.ndarray,
    origin: np.ndarray,
    options: SceneReadOptions,
    path: str,
):
  """Padded (F, A) agent fields of a scene and the agent counters."""
  frames, slots = options.max_scene_frames, options.max_scene_agents
  agents = raw.agents
  kept, stats = filter_agent_rows(agents, options.label_threshold)
  if kept.any() and agents["track_id"][kept].max() > _INT32_MAX:
    raise L5FormatError(
        f"{path}: scene {raw.index} agents field 'track_id' "
        f"value {agents['track_id'][kept].max()} exceeds int32"
    )
  unique = first_of_each_track_frame(raw.agent_frame, agents["track_id"])
  stats["rows_duplicate"] = int((kept & ~unique).sum())
  rows = np.flatnonzero(kept & unique)
  frame, track = raw.agent_frame[rows], agents["track_id"][rows].astype(
      np.int64
  )
  distance = np.linalg.norm(agents["centroid"][rows] - ego_xy[frame], axis=-1)
  kept_ids, stats["tracks_dropped"] = select_tracks(track, distance, slots)
  slot = np.searchsorted(kept_ids, track)
  in_slots = slot < len(kept_ids)
  in_slots[in_slots] = kept_ids[slot[in_slots]] == track[in_slots]
  stats["rows_dropped"] = int((~in_slots).sum())
  stats["tracks_kept"] = len(kept_ids)
  rows, frame, slot = rows[in_slots], frame[in_slots], slot[in_slots]
  stats["agent_rows_kept"] = len(rows)

  chosen = agents[rows]
  probabilities = chosen["label_probabilities"]
  label = probabilities.argmax(-1)

  def scatter(values, dtype, trailing=()):
    out = np.zeros((frames, slots) + trailing, dtype)
    out[frame, slot] = values
    return out

  fields = dict(
      agent_xy=scatter(chosen["centroid"] - origin, np.float32, (2,)),
      agent_yaw=scatter(chosen["yaw"], np.float32),
      agent_extent=scatter(chosen["extent"][:, :2], np.float32, (2,)),
      agent_velocity=scatter(chosen["velocity"], np.float32, (2,)),
      agent_label=scatter(label, np.int32),
      agent_label_prob=scatter(
          np.take_along_axis(probabilities, label[:, None], -1)[:, 0],
          np.float32,
      ),
      agent_valid=scatter(True, bool),
      agent_track_id=_padded(kept_ids.astype(np.int32), (slots,), np.int32),
  )
  fields["agent_track_id"][len(kept_ids) :] = -1
  return fields, stats


def _scene_map(
    raw: RawScene,
    ego_xy: np.ndarray,
    origin: np.ndarray,
    road_map: rm.RoadMap,
    chunks: map_chunks.LaneChunks,
    options: SceneReadOptions,
):
  """The scene's `MapPolylines`, padded (F, L) lane states and map counters."""
  polylines, chunk_lights, dropped = map_chunks.scene_map(
      road_map,
      chunks,
      ego_xy,
      origin,
      options.max_scene_lanes,
      options.max_crosswalks,
      options.crosswalk_points,
  )
  if polylines.lane_left.shape[1] != options.lane_points:
    # A map without lanes comes back with 2-point chunks; they hold no point, so
    # zero arrays of the configured P are the same map.
    lanes = (options.max_scene_lanes, options.lane_points)
    polylines = polylines.replace(
        lane_left=np.zeros(lanes + (2,), np.float32),
        lane_right=np.zeros(lanes + (2,), np.float32),
        lane_valid=np.zeros(lanes, bool),
    )
  active = active_faces_per_frame(raw.faces, raw.face_frame, raw.num_frames)
  states = rm.lane_states(road_map, chunk_lights, active)
  lane_state = _padded(
      states, (options.max_scene_frames, options.max_scene_lanes), np.int32
  )
  return polylines.replace(lane_state=lane_state[0]), lane_state, dropped


def build_scene_log(
    raw: RawScene,
    road_map: rm.RoadMap,
    chunks: map_chunks.LaneChunks,
    options: SceneReadOptions,
    path: str = "<memory>",
) -> tuple[structs.SceneLog, dict[str, int]]:
  """Padded, masked `SceneLog` of a raw scene, and its counters.

  Args:
    raw: the scene's records, at most `options.max_scene_frames` frames.
    road_map: the dataset's map; chunks: `map_chunks.chunk_lanes(road_map, P)`.
    options: padded sizes and the label filter.
    path: named in errors.

  Returns:
    (SceneLog with F, A, L, P, C, Q from `options`, positions relative to the
    ego's world position at the first frame; counters: see `read_scene`).
  """
  num_frames = raw.num_frames
  if num_frames > options.max_scene_frames:
    raise ValueError(
        f"{path}: scene {raw.index} has {num_frames} frames, more "
        f"than max_scene_frames={options.max_scene_frames}"
    )
  ego_xy, ego_yaw = ego_poses(raw.frames)
  origin = ego_xy[0].astype(np.float64)
  agent_fields, stats = _agent_tracks(raw, ego_xy, origin, options, path)
  polylines, lane_state, map_dropped = _scene_map(
      raw, ego_xy, origin, road_map, chunks, options
  )
  frames = options.max_scene_frames
  scene = structs.SceneLog(
      scene_index=np.int32(raw.index),
      origin=origin,
      num_frames=np.int32(num_frames),
      ego_xy=_padded(
          (ego_xy - origin).astype(np.float32), (frames, 2), np.float32
      ),
      ego_yaw=_padded(ego_yaw.astype(np.float32), (frames,), np.float32),
      map=polylines,
      lane_state=lane_state,
      **agent_fields,
  )
  counts_per_frame = np.bincount(raw.agent_frame, minlength=num_frames)
  stats.update(
      frames=num_frames,
      frames_truncated=raw.frames_truncated,
      agent_rows=len(raw.agents),
      frames_without_agents=int((counts_per_frame == 0).sum()),
      tl_face_rows=len(raw.faces),
      timestamp_gaps=count_timestamp_gaps(raw.frames),
      short_scene=int(num_frames < options.min_scene_frames),
      **map_dropped,
  )
  return scene, stats


# ------------------------------------------------------------------ the dataset


class L5ZarrDataset:
  """An L5 zarr dataset: validated on opening, read lazily one scene at a time.

  Attributes:
    path: the `.zarr` directory.
    options: padded sizes and filters of the scene records; None: the dataset
      reads raw rows only (`read_raw_scene`), not padded scenes.
    road_map: the dataset's map (empty when none is given).
  """

  def __init__(
      self,
      path,
      options: SceneReadOptions | None = None,
      road_map: rm.RoadMap | None = None,
  ):
    self.path = os.fspath(path)
    self.options = options
    self.road_map = road_map if road_map is not None else rm.empty_road_map()
    self._arrays = open_l5_group(self.path)
    scenes = self._arrays["scenes"]
    self._scene_frames = read_rows(scenes, 0, scenes.shape[0], self.path)[
        "frame_index_interval"
    ]
    check_intervals(
        self._scene_frames,
        self.num_frames,
        path=self.path,
        field="frame_index_interval",
        owner="scene",
        cover=True,
        allow_empty=False,
    )
    self._chunks = (
        None
        if options is None
        else map_chunks.chunk_lanes(self.road_map, options.lane_points)
    )
    self._last_read = None

  @property
  def num_scenes(self) -> int:
    return int(self._arrays["scenes"].shape[0])

  @property
  def num_frames(self) -> int:
    return int(self._arrays["frames"].shape[0])

  @property
  def num_agents(self) -> int:
    return int(self._arrays["agents"].shape[0])

  @property
  def num_tl_faces(self) -> int:
    return int(self._arrays["traffic_light_faces"].shape[0])

  def scene_frame_range(self, index: int) -> tuple[int, int]:
    """[start, stop) of scene `index`'s rows in the frames array."""
    if not 0 <= index < self.num_scenes:
      raise IndexError(
          f"{self.path}: scene {index} out of range " f"[0, {self.num_scenes})"
      )
    start, stop = self._scene_frames[index]
    return int(start), int(stop)

  def _owned_rows(
      self, frames: np.ndarray, field: str, array_name: str, first_frame: int
  ) -> tuple[np.ndarray, np.ndarray]:
    """Rows of `array_name` owned by frames, and each row's frame (0-based)."""
    intervals = frames[field]
    check_intervals(
        intervals,
        int(self._arrays[array_name].shape[0]),
        path=self.path,
        field=field,
        owner="frame",
        first_owner=first_frame,
    )
    rows = self._checked_rows(
        array_name, int(intervals[0, 0]), int(intervals[-1, 1])
    )
    owner = np.repeat(np.arange(len(frames)), intervals[:, 1] - intervals[:, 0])
    return rows, owner

  def _checked_rows(self, array_name: str, start: int, stop: int):
    """Rows [start, stop) of an array; values only damage makes are refused.

    Raises:
      DamagedChunkError: naming the chunk of the first offending row
        (`l5_checks.value_problems`, the non-strict checks).
    """
    array = self._arrays[array_name]
    rows = read_rows(array, start, stop, self.path)
    problems = l5_checks.value_problems(array_name, rows)
    if problems:
      offset, what = problems[0]
      row = start + offset
      raise DamagedChunkError(
          self.path,
          array_name,
          f"{array_name}/{row // array.chunks[0]}",
          f"row {row}",
          f"is corrupt: {what}",
      )
    return rows

  def read_raw_scene(
      self, index: int, max_frames: int | None = None
  ) -> RawScene:
    """The records of scene `index`, its first `max_frames` frames if given.

    A damaged chunk's `DamagedChunkError` names the scene being read.
    """
    try:
      return self._read_raw_scene(index, max_frames)
    except DamagedChunkError as e:
      raise e.while_reading(f"scene {index}") from e

  def _read_raw_scene(self, index: int, max_frames: int | None) -> RawScene:
    start, stop = self.scene_frame_range(index)
    kept_stop = stop if max_frames is None else min(stop, start + max_frames)
    frames = self._checked_rows("frames", start, kept_stop)
    pose = np.concatenate(
        [
            frames["ego_translation"],
            frames["ego_rotation"].reshape(len(frames), -1),
        ],
        -1,
    )
    bad = np.flatnonzero(~np.isfinite(pose).all(-1))
    if bad.size:
      raise L5FormatError(
          f"{self.path}: frame {start + bad[0]} of scene {index} "
          f"has a non-finite ego pose {pose[bad[0]].tolist()}"
      )
    agents, agent_frame = self._owned_rows(
        frames, "agent_index_interval", "agents", start
    )
    faces, face_frame = self._owned_rows(
        frames,
        "traffic_light_faces_index_interval",
        "traffic_light_faces",
        start,
    )
    return RawScene(
        index=index,
        frames=frames,
        agents=agents,
        faces=faces,
        agent_frame=agent_frame,
        face_frame=face_frame,
        frames_truncated=stop - kept_stop,
    )

  def read_scene(self, index: int) -> tuple[structs.SceneLog, dict[str, int]]:
    """Scene `index` as a padded `SceneLog` and its counters (below).

    The last scene read is kept, so asking for a scene's log and then its stats
    reads it once.

    Bad input, and what happens to it (counters are keys of the stats dict
    returned by `L5ZarrDataset.read_scene`):

    * not a zarr group, a missing array, a wrong dtype, broken index intervals,
      a non-finite ego pose, a track id beyond int32: `L5FormatError` naming the
      path, the array, the field or index and the offending value.
    * a truncated, corrupt or missing chunk: `DamagedChunkError` (an
      `L5FormatError` and an `integrity.DamagedDataError`) naming the path, the
      array, the chunk key and the scene; its size is checked against its blosc
      header before decoding (`l5_store`), so damage never crashes the process
      (zarr 2 would silently return fill values for a missing chunk).
    * values only damage makes (a probability outside [0, 1], an ego rotation
      that is no rotation: `l5_checks`): the same `DamagedChunkError`.
    * agent rows with a non-finite number (centroid, yaw, velocity, extent,
      label probabilities): skipped, `rows_nonfinite`.
    * agent rows with length or width <= 0: skipped, `rows_bad_extent`.
    * agent rows whose P(CAR..ANIMAL) <= label_threshold: the L5 filter,
      `rows_below_threshold`.
    * a second row of one track in one frame: skipped, `rows_duplicate`.
    * frames with no agent rows: fine, `frames_without_agents`.
    * scenes longer than `max_scene_frames`: truncated (the tail is not read), a
      warning is logged, `frames_truncated`.
    * scenes shorter than history + 1 + future frames: read as usual (the sample
      builder masks the missing frames), flagged `short_scene`.
    * more kept tracks than `max_scene_agents`: the tracks that come nearest to
      the ego over the scene are kept, the others counted in `tracks_dropped`
      and `rows_dropped`.
    * frame timestamps not 0.05-0.15 s apart: read as usual, `timestamp_gaps`.
    """
    if self.options is None:
      raise ValueError(
          f"{self.path}: opened without SceneReadOptions, so it reads raw rows"
          " only; open it with SceneReadOptions.from_config(config.data)"
      )
    if self._last_read is not None and self._last_read[0] == index:
      return self._last_read[1]
    raw = self.read_raw_scene(index, self.options.max_scene_frames)
    if raw.frames_truncated:
      logging.warning(
          "%s: scene %d has %d frames; truncated to max_scene_frames" "=%d",
          self.path,
          index,
          raw.num_frames + raw.frames_truncated,
          self.options.max_scene_frames,
      )
    result = build_scene_log(
        raw, self.road_map, self._chunks, self.options, self.path
    )
    self._last_read = (index, result)
    return result
