"""AV-grade perception of the simulated world, as L5 zarr records.

What an AV stack's tracker would report, per frame, from a roof-mounted lidar-like
sensor at the ego (`occlusion.py`): moving vehicles, cyclists, pedestrians, parked
cars and street clutter all around it that the sensor can see.

Detection (range, occlusion, fall-off with distance): `detect`; tracking
(coasting, noise): `track`; track ids and how often they change (`IdChurn`):
`id_fragments`, `track_ids`; label beliefs: `label_beliefs`; traffic light
faces: `_face_rows`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax import host_geometry
from avplan_jax.data import l5_format
from avplan_jax.data import conventions
from avplan_jax.synthetic.traffic import agent_types
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.perception import occlusion
from avplan_jax.synthetic.simulation import simulator

RANGE_M = 150.0  # nothing is detected beyond; lights are listed up to here
# Vehicles are logged for perception only while their lane comes this close
# to the ego (`simulator.simulate`): a vehicle's centre lies within a few
# metres of its lane's box, so none within RANGE_M is left out.
LOG_RADIUS_M = RANGE_M + 10.0
# Distance at which half the detections of a kind succeed [m]: fewer lidar
# returns come back from small objects (by kind; the ego is no object). Calibrated
# against the real L5 scene's distances of kept agents (49 / 72 / 92 % within
# 40 / 60 / 100 m; `describe_data SYNTH --compare REAL.zarr`).
_HALF_RANGE_BY_KIND = {
    agent_types.CAR: 85.0,
    agent_types.VAN: 90.0,
    agent_types.TRUCK: 95.0,
    agent_types.BUS: 95.0,
    agent_types.CYCLIST: 65.0,
    agent_types.PEDESTRIAN: 50.0,
    agent_types.PARKED_CAR: 85.0,
    agent_types.CLUTTER: 40.0,
}
HALF_RANGE_M = np.array(
    [_HALF_RANGE_BY_KIND.get(k, 0.0) for k in range(agent_types.NUM_KINDS)]
)
RANGE_SOFTNESS_M = 10.0  # logistic fall-off of the detection chance
PARTIAL_MISS = 0.3  # miss chance of a partly hidden object: this x hidden share
COAST_FRAMES = 5  # a lost track is reported this many frames more (0.5 s)
OCCLUDER_KINDS = (
    agent_types.CAR,
    agent_types.VAN,
    agent_types.TRUCK,
    agent_types.BUS,
    agent_types.PARKED_CAR,
)
_STREAM_DETECT = 52
_FRAMES_PER_CHUNK = 16  # frames whose occlusion tables are built at once
_DT_S = l5_format.TIMESTAMP_STEP_NS * 1e-9
HOST = "synthetic"
BASE_TIME_NS = 1_600_000_000 * 1_000_000_000  # 2020-09-13, an arbitrary epoch
SCENE_SPACING_NS = 60 * 1_000_000_000  # scenes start a minute apart
UNSURE_FRACTION = 0.04  # tracks whose belief is mostly UNKNOWN
SPLIT_FRACTION = 0.12  # tracks that split their belief with a confused class
_STREAM_LABEL = 51
_NUM_LABELS = len(conventions.L5_LABELS)
_UNKNOWN = conventions.L5_LABEL_INDEX["UNKNOWN"]
_DONTCARE = conventions.L5_LABEL_INDEX["DONTCARE"]
STATIC_KINDS = (agent_types.PARKED_CAR, agent_types.CLUTTER)


@dataclasses.dataclass
class Records:
  """L5 records of consecutive scenes; intervals start at 0 for the first row.

  Attributes: scenes, frames, agents, faces: 1-D arrays of the `l5_format`
  dtypes SCENE_DTYPE, FRAME_DTYPE, AGENT_DTYPE and TL_FACE_DTYPE.
  """

  scenes: np.ndarray
  frames: np.ndarray
  agents: np.ndarray
  faces: np.ndarray


def label_beliefs(
    scene_key: np.ndarray, object_key: np.ndarray, kind: np.ndarray
) -> np.ndarray:
  """(S, O, 17) float32 label probabilities of objects (S, O) of kinds (S, O).

  Label beliefs are drawn per track: most tracks are one-hot on their class;
  some split their belief with a class a tracker confuses it with; a few are
  unsure (most of the belief on UNKNOWN), and clutter is UNKNOWN/DONTCARE. The
  usual "P(CAR..ANIMAL) > 0.5" filter removes the unsure tracks and the clutter.
  """
  u = counter_random.uniform(scene_key[:, None], object_key, _STREAM_LABEL, 0)
  share = counter_random.uniform(
      scene_key[:, None], object_key, _STREAM_LABEL, 1
  )
  label = agent_types.LABEL[kind]
  confused = agent_types.CONFUSED_LABEL[kind]
  clutter = kind == agent_types.CLUTTER
  unsure = ~clutter & (u < UNSURE_FRACTION)
  split = ~clutter & ~unsure & (u < UNSURE_FRACTION + SPLIT_FRACTION)
  main = np.where(
      unsure, 0.1 + 0.35 * share, np.where(split, 0.55 + 0.4 * share, 1.0)
  )
  main = np.where(clutter, 0.6 + 0.4 * share, main)
  second = np.where(unsure, _UNKNOWN, np.where(clutter, _DONTCARE, confused))
  beliefs = np.zeros(kind.shape + (_NUM_LABELS,), np.float32)
  np.put_along_axis(
      beliefs, label[..., None], main[..., None].astype(np.float32), axis=-1
  )
  rest = (1.0 - main).astype(np.float32)
  current = np.take_along_axis(beliefs, second[..., None], axis=-1)
  np.put_along_axis(
      beliefs, second[..., None], current + rest[..., None], axis=-1
  )
  return beliefs


def _rotation(yaw: np.ndarray) -> np.ndarray:
  """(F,) yaw -> (F, 3, 3) rotation about z."""
  c, s = np.cos(yaw), np.sin(yaw)
  rotation = np.zeros(yaw.shape + (3, 3))
  rotation[..., 0, 0], rotation[..., 0, 1] = c, -s
  rotation[..., 1, 0], rotation[..., 1, 1] = s, c
  rotation[..., 2, 2] = 1.0
  return rotation


@dataclasses.dataclass(frozen=True)
class IdChurn:
  """How often the tracker gives an object a new track id.

  The real L5 scene's tracks are short: a median 6 kept frames per id (p10 3,
  p90 40, 375 ids in 248 frames; `describe_data SYNTH --compare REAL.zarr`),
  and no id is ever reported again after a frame without it. Geometric sensor
  noise is drawn per track id (`pipeline.degrade`), so the churn sets how long
  each noise draw lasts.

  Attributes:
    new_id_after_gap: an object reported again after frames without a report
      (lost past its coasting, or out of range) comes back under a new id.
    median_frames: median lifetime of an id in reported frames, after which the
      tracker switches the object to a new id (0: no switches).
    log_sd: natural-log standard deviation of the log-normal lifetime.
    min_frames: the shortest lifetime drawn.
  """

  # Fitted by hand on two generated worlds (8 scenes of seeds 0 and 1): the
  # kept tracks' lengths come out p10 / p50 / p90 3 / 6 / 33-38 frames, 340-390
  # ids per scene (the drawn median is above the seen one: a lifetime also ends
  # at a gap, out of range or at the scene's end).
  new_id_after_gap: bool = True
  median_frames: float = 10.0
  log_sd: float = 1.7
  min_frames: int = 3


# The second edition's tracker (matched to the real scene), and the first
# edition's: one id per object for the whole scene.
DEFAULT_CHURN = IdChurn()
NO_CHURN = IdChurn(new_id_after_gap=False, median_frames=0.0)
_STREAM_CHURN = 53


def id_lifetimes(
    scene_key: np.ndarray,
    object_key: np.ndarray,
    fragment: np.ndarray,
    churn: IdChurn,
) -> np.ndarray:
  """(...) lifetimes [reported frames] of fragments numbered `fragment` (...)
  of objects `object_key` (...) of scenes `scene_key` (...): counter-based
  draws, so a scene's ids do not depend on its batch."""
  if churn.median_frames <= 0:
    return np.full(np.shape(fragment), np.inf)
  z = counter_random.normal(scene_key, object_key, _STREAM_CHURN, fragment)
  return np.maximum(
      churn.min_frames, np.round(churn.median_frames * np.exp(churn.log_sd * z))
  )


def id_fragments(
    reported: np.ndarray,
    scene_key: np.ndarray,
    object_key: np.ndarray,
    churn: IdChurn,
) -> np.ndarray:
  """(F, S, O) int32 number of the id fragment of each object at each frame.

  `reported` (F, S, O) frame-major: the tracks reported. An object's fragments
  count from 0 at its first report; a new one starts when it is reported again
  after a gap (with `churn.new_id_after_gap`) or when the current one has been
  reported for its drawn lifetime (`id_lifetimes`). Frames without a report
  hold the last fragment (-1 before the first).
  """
  num_scenes, num_objects = reported.shape[1:]
  fragment = np.full((num_scenes, num_objects), -1, np.int32)
  age = np.zeros((num_scenes, num_objects), np.int32)
  lifetime = np.zeros((num_scenes, num_objects))
  before = np.zeros((num_scenes, num_objects), bool)
  out = np.empty(reported.shape, np.int32)
  for f, now in enumerate(reported):
    regained = ~before if churn.new_id_after_gap else fragment < 0
    new = now & (regained | (age >= lifetime))
    fragment = np.where(new, fragment + 1, fragment)
    cell = np.nonzero(new)
    lifetime[cell] = id_lifetimes(
        scene_key[cell[0]], object_key[cell], fragment[cell], churn
    )
    age = np.where(new, 1, age + now)
    out[f] = fragment
    before = now
  return out


def track_ids(
    scene: np.ndarray, obj: np.ndarray, fragment: np.ndarray
) -> np.ndarray:
  """(R,) uint64 track ids 1, 2, ... per scene of rows (R,) in L5 order.

  Rows come sorted by scene, then frame; each (object, fragment) pair is one
  track, numbered per scene in order of first appearance (frame, then object
  index). Object indices depend on the padding of the batch a scene was
  simulated in; ids by first appearance do not.
  """
  if not len(scene):
    return np.zeros(0, np.uint64)
  # fragment < 2^31 and obj < 2^31: one int64 key per (scene, object, fragment).
  key = (scene.astype(np.int64) << 42) | (obj.astype(np.int64) << 21) | fragment
  unique, first, inverse = np.unique(
      key, return_index=True, return_inverse=True
  )
  rank = np.empty(len(unique), np.int64)
  rank[np.argsort(first, kind="stable")] = np.arange(len(unique))
  # Rows are scene-major, so each scene's first track has the lowest rank.
  scene_of_track = scene[first]
  scene_start = np.full(scene_of_track.max() + 1, np.iinfo(np.int64).max)
  np.minimum.at(scene_start, scene_of_track, rank)
  return (rank - scene_start[scene_of_track] + 1)[inverse].astype(np.uint64)


def _frame_major(array: np.ndarray) -> np.ndarray:
  """(S, F, ...) -> (F, S, ...) view (the log's storage order; no copy)."""
  return np.moveaxis(array, 1, 0)


def detection_chance(
    distance: np.ndarray, kind: np.ndarray, visible: np.ndarray
) -> np.ndarray:
  """(...) chance that the sensor reports objects of kind (...) at distance
  (...) [m] of which the share `visible` (...) is in sight."""
  fade = 1.0 / (
      1.0 + np.exp((distance - HALF_RANGE_M[kind]) / RANGE_SOFTNESS_M)
  )
  partial = 1.0 - PARTIAL_MISS * (1.0 - visible)
  return np.where((visible > 0.0) & (distance < RANGE_M), fade * partial, 0.0)


def detect(city: cm.CityMap, log: simulator.SimLog, scene_keys: np.ndarray):
  """What the sensor detects at each frame, before tracking.

  Returns (detected, in_range): (F, S, O) bool frame-major arrays (the log's
  storage order) of the objects detected and of those present within RANGE_M.

  Detection. An object is a candidate within `RANGE_M` of the ego. It is not
  detected when it is fully hidden behind a building (the city blocks) or behind
  a vehicle that rises above its sight line (vans and trucks hide the cars
  behind them; cars hide what is low and close behind them). A partly hidden one
  is missed with a chance up to `PARTIAL_MISS` (in proportion to the hidden
  share of its silhouette). Detection also fades with distance, as a lidar's
  returns thin out: the chance of a detection is 1/2 at `HALF_RANGE_M` of its
  kind (smaller for small objects) and falls off over `RANGE_SOFTNESS_M`. Draws
  are counter-based per (scene, object, frame), so a scene's detections do not
  depend on its batch.
  """
  # The log is stored frame-major: work there, a few frames at a time so that
  # the occlusion tables stay small.
  xy = _frame_major(log.object_xy)
  yaw = _frame_major(log.object_yaw)
  ego = _frame_major(log.ego_xy)
  present = _frame_major(log.object_present)
  num_frames, num_scenes, num_objects = present.shape
  kind = log.object_kind.reshape(-1)
  extent = log.object_extent.reshape(-1, 3)
  occludes = np.isin(kind, OCCLUDER_KINDS)
  # Each object's detection draws: a key per object, counted by frame.
  track_key = counter_random.hash_keys(
      np.asarray(scene_keys)[:, None], log.object_key, _STREAM_DETECT
  ).reshape(-1)
  detected = np.zeros(present.shape, bool)
  in_range = np.empty(present.shape, bool)
  for f in range(0, num_frames, _FRAMES_PER_CHUNK):
    chunk = slice(f, f + _FRAMES_PER_CHUNK)
    dx = xy[chunk, ..., 0] - ego[chunk, :, None, 0]
    dy = xy[chunk, ..., 1] - ego[chunk, :, None, 1]
    near = present[chunk] & (dx * dx + dy * dy < RANGE_M**2)
    in_range[chunk] = near
    cell = near.reshape(-1).nonzero()[0]  # (frame in chunk, scene, object)
    view, obj = np.divmod(cell, num_objects)
    scene = view % num_scenes
    per_object = scene * num_objects + obj
    sensor = ego[chunk].reshape(-1, 2)
    offset = np.stack(
        [dx.reshape(-1).take(cell), dy.reshape(-1).take(cell)], -1
    )
    sil = occlusion.silhouettes(
        view,
        offset,
        yaw[chunk].reshape(-1).take(cell),
        extent.take(per_object, axis=0),
    )
    walls = occlusion.building_depth(sensor, city.building_corners, RANGE_M)
    visible = occlusion.visible_fraction(sil, walls, occludes.take(per_object))
    distance = np.hypot(offset[:, 0], offset[:, 1])
    chance = detection_chance(distance, kind.take(per_object), visible)
    draw = counter_random.uniform(
        track_key.take(per_object), f + view // num_scenes
    )
    detected[chunk].reshape(-1)[cell] = draw < chance
  return detected, in_range


def track(detected: np.ndarray, in_range: np.ndarray):
  """The tracker's output of per-frame detections (F, ...) bool.

  Returns (reported, source): (F, ...) bool tracks reported (detected, or lost
  at most COAST_FRAMES frames ago and still within range) and (F, ...) int16
  frame of each one's last detection (where its state is extrapolated from).

  Tracking. A track is reported while detected and coasts for up to
  `COAST_FRAMES` frames after its last detection (its position extrapolated at
  the last detected velocity) while the object is still within range. Track
  ids are the perceive step's (`id_fragments`, `track_ids`). Small tracking
  noise is added: a few centimetres on the centroid, ~1% on the extent, ~0.6
  degrees on yaw, 5 cm/s on velocity.
  """
  frame = np.arange(len(detected), dtype=np.int16).reshape(
      (-1,) + (1,) * (detected.ndim - 1)
  )
  source = np.where(detected, frame, np.int16(-COAST_FRAMES - 1))
  np.maximum.accumulate(source, axis=0, out=source)
  reported = in_range & (frame - source <= COAST_FRAMES)
  return reported, source


def _agent_rows(log, seen, source, fragment, noise, beliefs):
  """Agent rows of all scenes (tracks `seen` (S, F, O)) in L5 order; `source`
  and `fragment` (F, S, O) frame-major: the frame each track's state is
  extrapolated from and its id fragment (`id_fragments`)."""
  num_scenes, num_objects = log.object_kind.shape
  # Scene, frame, then object order (a scene-major copy first: np.nonzero is
  # slow on the frame-major view).
  cell = np.ascontiguousarray(seen).reshape(-1).nonzero()[0]
  scene, cell = np.divmod(cell, seen.shape[1] * num_objects)
  frame, obj = np.divmod(cell, num_objects)
  # Flat indices into the frame-major per-frame arrays and the (S, O) ones.
  per_frame = (frame * num_scenes + scene) * num_objects + obj
  source_frame = source.reshape(-1).take(per_frame).astype(np.int64)
  per_source = (source_frame * num_scenes + scene) * num_objects + obj
  age_s = ((frame - source_frame) * _DT_S)[:, None]
  per_object = scene * num_objects + obj
  take = (
      lambda array, cells, width: _frame_major(array)
      .reshape((-1,) + width)
      .take(cells, axis=0)
  )
  # What is fixed per object (label belief) is written per object once and
  # copied row by row with it; its ids change with its fragments.
  per_track = np.zeros(num_scenes * num_objects, l5_format.AGENT_DTYPE)
  per_track["label_probabilities"] = beliefs.reshape(-1, _NUM_LABELS)
  rows = per_track.take(per_object)
  rows["track_id"] = track_ids(scene, obj, fragment.reshape(-1).take(per_frame))
  static = np.isin(log.object_kind.reshape(-1).take(per_object), STATIC_KINDS)
  velocity = np.where(
      static[:, None], 0.0, take(log.object_velocity, per_source, (2,))
  )
  # A coasting track moves on at its last detected velocity.
  rows["centroid"] = (
      take(log.object_xy, per_source, (2,))
      + age_s * velocity
      + 0.03 * noise[:, :2]
  )
  rows["extent"] = log.object_extent.reshape(-1, 3).take(per_object, axis=0) * (
      1.0 + 0.01 * noise[:, 2:5]
  )
  yaw = take(log.object_yaw, per_source, ()) + 0.01 * noise[:, 5]
  rows["yaw"] = (yaw + np.pi) % (2.0 * np.pi) - np.pi
  rows["velocity"] = np.where(
      static[:, None], 0.0, velocity + 0.05 * noise[:, 6:8]
  )
  return rows


def _face_rows(city: cm.CityMap, log):
  """Traffic-light face rows of all scenes, in L5 order, and the number of
  rows of each frame (S, F).

  Traffic lights: for every light within range, one row per face (red, yellow,
  green) with the lit face ACTIVE and the others INACTIVE.
  """
  ego = log.ego_xy[:, :, None]  # (S, F, 1, 2)
  distance = host_geometry.length_np(city.light_position[None, None] - ego)
  seen = distance < RANGE_M  # (S, F, NT)
  scene, frame, light = np.nonzero(seen)
  colour = log.light_colour[scene, frame, light]
  # The three rows of a light are fixed by its colour: one template row triple
  # per (light, colour), copied for each light seen.
  num_lights = len(city.light_faces)
  template = np.zeros((num_lights, 3, 3), l5_format.TL_FACE_DTYPE)
  template["face_id"] = np.asarray(city.light_faces, dtype="<U16")[:, None]
  template["traffic_light_id"] = np.asarray(
      [l.id for l in city.road_map.lights], dtype="<U16"
  )[:, None, None]
  lit = np.arange(3)[:, None] == np.arange(3)[None]  # (colour, face)
  status = np.zeros((3, 3, 3), np.float32)
  status[..., 0] = lit  # ACTIVE
  status[..., 1] = ~lit  # INACTIVE
  template["traffic_light_face_status"] = status
  rows = template.reshape(num_lights * 3, 3).take(light * 3 + colour, axis=0)
  return rows.reshape(-1), 3 * seen.sum(axis=2)


def _intervals(counts: np.ndarray) -> np.ndarray:
  """(n,) counts -> (n, 2) consecutive half-open [start, end) from 0."""
  end = np.cumsum(counts)
  return np.stack([end - counts, end], -1)


def perceive(
    city: cm.CityMap,
    log: simulator.SimLog,
    scene_indices,
    scene_keys: np.ndarray,
    seed: int,
    churn: IdChurn = DEFAULT_CHURN,
) -> Records:
  """L5 records of the logged scenes (numbered `scene_indices` in the dataset);
  `churn`: how often track ids change."""
  num_scenes, num_frames = log.ego_yaw.shape
  beliefs = label_beliefs(scene_keys, log.object_key, log.object_kind)
  reported, source = track(*detect(city, log, scene_keys))
  fragment = id_fragments(reported, scene_keys, log.object_key, churn)
  seen = np.moveaxis(reported, 0, 1)  # (S, F, O)
  agent_counts = seen.sum(axis=2)  # (S, F)
  # Tracking noise from a generator per scene: the same whatever the batch.
  noise = np.concatenate(
      [
          np.random.default_rng(
              [seed & 0xFFFFFFFF, int(index), 0x706572]
          ).standard_normal((int(count), 8), np.float32)
          for index, count in zip(scene_indices, agent_counts.sum(axis=1))
      ]
  )
  agents = _agent_rows(log, seen, source, fragment, noise, beliefs)
  faces, face_counts = _face_rows(city, log)

  frames = np.zeros(num_scenes * num_frames, l5_format.FRAME_DTYPE)
  start = BASE_TIME_NS + np.asarray(scene_indices, np.int64) * SCENE_SPACING_NS
  step = np.arange(num_frames, dtype=np.int64) * l5_format.TIMESTAMP_STEP_NS
  frames["timestamp"] = (start[:, None] + step[None]).ravel()
  frames["agent_index_interval"] = _intervals(agent_counts.ravel())
  frames["traffic_light_faces_index_interval"] = _intervals(face_counts.ravel())
  translation = np.zeros((num_scenes, num_frames, 3))
  translation[..., :2] = log.ego_xy
  frames["ego_translation"] = translation.reshape(-1, 3)
  frames["ego_rotation"] = _rotation(log.ego_yaw.reshape(-1))

  scenes = np.zeros(num_scenes, l5_format.SCENE_DTYPE)
  scenes["frame_index_interval"] = _intervals(np.full(num_scenes, num_frames))
  scenes["host"] = HOST
  scenes["start_time"] = start
  scenes["end_time"] = start + num_frames * l5_format.TIMESTAMP_STEP_NS
  return Records(scenes=scenes, frames=frames, agents=agents, faces=faces)
