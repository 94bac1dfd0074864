"""What is in a dataset: the summary a user wants before training on it.

Works on the raw records of each scene (`SceneSource.raw_scene`), so the numbers
are exact and independent of padding: an agent row is "kept" when the scene reader
would turn it into an observation by the row filter (finite values, positive
extent, P(CAR..ANIMAL) > label_threshold); the per-scene track cap and duplicate
rows are reported by the reader's own stats, not here.

`describe_source(source, options)` returns a JSON-ready nested dict;
`format_summary` renders it as a table (`python -m experiments.describe_data`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import tqdm

from avplan_jax.data import l5_format
from avplan_jax.data import l5_zarr
from avplan_jax.data import road_map as rm
from avplan_jax.data import structs

DISTANCE_BANDS_M = (20.0, 40.0, 60.0, 100.0)
STOPPED_SPEED_MPS = 0.5
SPEED_PERCENTILES = (10, 50, 90)
_LISTED_SCENES = 20  # scene indices listed per length issue


@dataclasses.dataclass
class SceneFacts:
  """Per-scene raw facts that the dataset summary adds up.

  Attributes:
    num_frames: frames of the scene.
    rows_per_frame: (F,) agent rows per frame, before the filter.
    kept_per_frame: (F,) rows passing the row filter per frame.
    skipped: {"rows_nonfinite", "rows_bad_extent", "rows_below_threshold"}.
    label_counts: (17,) argmax label of each kept row, counted.
    within_band: (len(DISTANCE_BANDS_M),) kept rows within each distance of
      the ego at their frame.
    faces_per_frame: (F,) traffic-light face rows per frame.
    active_faces: face rows whose ACTIVE probability is > 0.5.
    ego_speed: (S,) ego speed between consecutive frames [m/s] (pairs with a
      positive timestamp step).
    timestamp_gaps: steps not 0.1 +- 0.05 s.
  """

  num_frames: int
  rows_per_frame: np.ndarray
  kept_per_frame: np.ndarray
  skipped: dict[str, int]
  label_counts: np.ndarray
  within_band: np.ndarray
  faces_per_frame: np.ndarray
  active_faces: int
  ego_speed: np.ndarray
  timestamp_gaps: int


def ego_speeds(frames: np.ndarray) -> np.ndarray:
  """(F,) frames -> (S,) ego speed [m/s] over consecutive frames, S <= F - 1.

  Pairs whose timestamps do not increase are left out (no speed can be measured).
  """
  xy, _ = l5_zarr.ego_poses(frames)
  step_s = np.diff(frames["timestamp"]) * 1e-9
  distance = np.linalg.norm(np.diff(xy, axis=0), axis=-1)
  forward = step_s > 0
  return distance[forward] / step_s[forward]


def scene_facts(raw: l5_zarr.RawScene, label_threshold: float) -> SceneFacts:
  """The facts of one scene's raw records."""
  frames = raw.num_frames
  kept, skipped = l5_zarr.filter_agent_rows(raw.agents, label_threshold)
  kept_frame = raw.agent_frame[kept]
  ego_xy, _ = l5_zarr.ego_poses(raw.frames)
  distance = np.linalg.norm(raw.agents["centroid"][kept] - ego_xy[kept_frame],
                            axis=-1)
  labels = raw.agents["label_probabilities"][kept].argmax(-1)
  status = raw.faces["traffic_light_face_status"][:, l5_format.FACE_ACTIVE]
  return SceneFacts(
      num_frames=frames,
      rows_per_frame=np.bincount(raw.agent_frame, minlength=frames),
      kept_per_frame=np.bincount(kept_frame, minlength=frames),
      skipped=skipped,
      label_counts=np.bincount(labels, minlength=len(structs.L5_LABELS)),
      within_band=np.array([(distance <= band).sum()
                            for band in DISTANCE_BANDS_M]),
      faces_per_frame=np.bincount(raw.face_frame, minlength=frames),
      active_faces=int((status > 0.5).sum()),
      ego_speed=ego_speeds(raw.frames),
      timestamp_gaps=l5_zarr.count_timestamp_gaps(raw.frames),
  )


def _spread(values: np.ndarray) -> dict[str, float]:
  """Mean, median and max of (n,) values (zeros when empty)."""
  if not len(values):
    return {"mean": 0.0, "median": 0.0, "max": 0.0}
  return {"mean": float(values.mean()), "median": float(np.median(values)),
          "max": float(values.max())}


def _fraction(count, total) -> float:
  return float(count) / float(total) if total else 0.0


def _speed_summary(speed: np.ndarray) -> dict[str, float]:
  summary = {"mean": float(speed.mean()) if len(speed) else 0.0}
  for q in SPEED_PERCENTILES:
    summary[f"p{q}"] = float(np.percentile(speed, q)) if len(speed) else 0.0
  summary["max"] = float(speed.max()) if len(speed) else 0.0
  summary["stopped_fraction"] = _fraction((speed < STOPPED_SPEED_MPS).sum(),
                                          len(speed))
  return summary


def _length_summary(lengths: np.ndarray,
                    options: l5_zarr.SceneReadOptions) -> dict:
  short = np.flatnonzero(lengths < options.min_scene_frames)
  long = np.flatnonzero(lengths > options.max_scene_frames)
  return {
      "min_frames": int(lengths.min()) if len(lengths) else 0,
      "median_frames": float(np.median(lengths)) if len(lengths) else 0.0,
      "max_frames": int(lengths.max()) if len(lengths) else 0,
      "frames_needed_per_sample": options.min_scene_frames,
      "short_scenes": len(short),
      "short_scene_indices": short[:_LISTED_SCENES].tolist(),
      "max_scene_frames": options.max_scene_frames,
      "truncated_scenes": len(long),
      "truncated_scene_indices": long[:_LISTED_SCENES].tolist(),
  }


def map_summary(road_map: rm.RoadMap) -> dict[str, int]:
  """Element counts of a `RoadMap`."""
  return {
      "lanes": len(road_map.lanes),
      "lanes_with_lights": sum(bool(lane.light_ids) for lane in road_map.lanes),
      "crosswalks": len(road_map.crosswalks),
      "traffic_lights": len(road_map.lights),
      "light_faces": sum(len(light.face_colours) for light in road_map.lights),
  }


def summarize(facts: list[SceneFacts], road_map: rm.RoadMap,
              options: l5_zarr.SceneReadOptions) -> dict:
  """The dataset summary (JSON-ready nested dict) of per-scene facts."""
  lengths = np.array([f.num_frames for f in facts], np.int64)
  joined = {name: np.concatenate([getattr(f, name) for f in facts])
            if facts else np.zeros((0,))
            for name in ("rows_per_frame", "kept_per_frame", "faces_per_frame",
                         "ego_speed")}
  frames = int(lengths.sum())
  kept = int(joined["kept_per_frame"].sum())
  labels = sum((f.label_counts for f in facts), np.zeros(len(structs.L5_LABELS)))
  within = sum((f.within_band for f in facts), np.zeros(len(DISTANCE_BANDS_M)))
  faces = int(joined["faces_per_frame"].sum())
  return {
      "scenes": len(facts),
      "frames": frames,
      "hours": frames / structs.FRAMES_PER_HOUR,
      "agents": {
          "rows": int(joined["rows_per_frame"].sum()),
          "kept_rows": kept,
          "label_threshold": options.label_threshold,
          **{key: sum(f.skipped[key] for f in facts)
             for key in ("rows_nonfinite", "rows_bad_extent",
                         "rows_below_threshold")},
          "frames_without_agents": int((joined["rows_per_frame"] == 0).sum()),
          "per_frame_before_filter": _spread(joined["rows_per_frame"]),
          "per_frame_after_filter": _spread(joined["kept_per_frame"]),
      },
      "labels_of_kept_agents": {
          structs.L5_LABELS[i]: int(labels[i]) for i in np.argsort(-labels,
                                                                   kind="stable")
          if labels[i] > 0},
      "kept_agents_within": {f"{band:g}m": _fraction(count, kept)
                             for band, count in zip(DISTANCE_BANDS_M, within)},
      "traffic_light_faces": {
          "rows": faces,
          "per_frame_mean": _fraction(faces, frames),
          "active_fraction": _fraction(sum(f.active_faces for f in facts), faces),
      },
      "ego_speed_mps": _speed_summary(joined["ego_speed"]),
      "scene_length": {
          **_length_summary(lengths, options),
          "timestamp_gaps": sum(f.timestamp_gaps for f in facts),
      },
      "map": map_summary(road_map),
  }


def describe_source(source, options: l5_zarr.SceneReadOptions,
                    max_scenes: int | None = None, progress: bool = True) -> dict:
  """Summary of a `datasets.SceneSource` (its first `max_scenes` scenes if given).

  Args:
    source: any `SceneSource` (e.g. `datasets.open_scene_source(path, config)`).
    options: the reader options (label threshold, sample window, max frames).
    max_scenes: look at this many scenes only (a quick look at a big dataset).
    progress: show a tqdm bar over scenes.

  Returns:
    Nested dict of plain numbers, lists and strings (see `summarize`), with the
    source's path under "path".
  """
  count = source.num_scenes if max_scenes is None else min(max_scenes,
                                                           source.num_scenes)
  facts = [scene_facts(source.raw_scene(i), options.label_threshold)
           for i in tqdm.trange(count, desc="describe", unit="scene",
                                disable=not progress)]
  return {"path": source.path, **summarize(facts, source.road_map, options)}


def _format_value(value) -> str:
  if isinstance(value, float):
    return f"{value:.4g}"
  return str(value)


def format_summary(summary: dict) -> str:
  """The summary as an aligned two-column table, one block per section."""
  lines = []

  def emit(key, value, depth):
    indent = "  " * depth
    if isinstance(value, dict):
      lines.append(f"{indent}{key}")
      for sub_key, sub_value in value.items():
        emit(sub_key, sub_value, depth + 1)
    else:
      lines.append(f"{indent}{key:<{34 - len(indent)}} {_format_value(value)}")

  for key, value in summary.items():
    emit(key, value, 0)
  return "\n".join(lines)
