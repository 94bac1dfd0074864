"""What is in a dataset: the summary a user wants before training on it.

Works on the raw records of each scene (`SceneSource.raw_scene`), so the numbers
are exact and independent of padding: an agent row is "kept" when the scene reader
would turn it into an observation by the row filter (finite values, positive
extent, P(CAR..ANIMAL) > label_threshold); the per-scene track cap and duplicate
rows are reported by the reader's own stats, not here.

`describe_source(source, options)` returns a JSON-ready nested dict;
`format_summary` renders it as a table (`python -m experiments.describe_data`),
`format_comparison` two of them side by side (`--compare`). The summary's
"distributions" (histograms of the kept agents' distance and bearing and of the
ego speed) are left out of the tables; `plots.dataset_plots` draws them.

Expert events (synthetic datasets: `expert_events.json` beside the zarr) are
counted per hour of driving; other datasets have none.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import tqdm

from avplan_jax import config_identity
from avplan_jax.data import l5_format
from avplan_jax.data import l5_zarr
from avplan_jax.data import road_map as rm
from avplan_jax.data import structs

DISTANCE_BANDS_M = (20.0, 40.0, 60.0, 100.0)
FOV_DEG = (70.0, 130.0, 270.0)  # the study's fields of view, centred ahead
STOPPED_SPEED_MPS = 0.5
SPEED_PERCENTILES = (10, 50, 90, 95)
TRACK_PERCENTILES = (10, 50, 90)
# Histogram edges of the distributions (the last bin also holds what is beyond).
DISTANCE_EDGES_M = np.arange(0.0, 205.0, 5.0)
BEARING_EDGES_DEG = np.arange(-180.0, 181.0, 10.0)
SPEED_EDGES_MPS = np.arange(0.0, 20.5, 0.5)
EVENTS_FILE = "expert_events.json"  # synthetic datasets: `generate.EVENTS_FILE`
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
    within_fov: (len(FOV_DEG),) kept rows within each field of view centred
      on the ego's heading.
    distance_hist: kept rows per DISTANCE_EDGES_M bin.
    bearing_hist: kept rows per BEARING_EDGES_DEG bin (0 = ahead, + = left).
    track_lengths: (T,) kept rows of each track id (frames it is reported).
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
  within_fov: np.ndarray
  distance_hist: np.ndarray
  bearing_hist: np.ndarray
  track_lengths: np.ndarray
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
  ego_xy, ego_yaw = l5_zarr.ego_poses(raw.frames)
  offset = raw.agents["centroid"][kept] - ego_xy[kept_frame]
  distance = np.linalg.norm(offset, axis=-1)
  bearing = np.degrees(
      (np.arctan2(offset[:, 1], offset[:, 0]) - ego_yaw[kept_frame] + np.pi)
      % (2.0 * np.pi)
      - np.pi
  )
  _, track_lengths = np.unique(raw.agents["track_id"][kept], return_counts=True)
  labels = raw.agents["label_probabilities"][kept].argmax(-1)
  status = raw.faces["traffic_light_face_status"][:, l5_format.FACE_ACTIVE]
  return SceneFacts(
      num_frames=frames,
      rows_per_frame=np.bincount(raw.agent_frame, minlength=frames),
      kept_per_frame=np.bincount(kept_frame, minlength=frames),
      skipped=skipped,
      label_counts=np.bincount(labels, minlength=len(structs.L5_LABELS)),
      within_band=np.array(
          [(distance <= band).sum() for band in DISTANCE_BANDS_M]
      ),
      within_fov=np.array(
          [(np.abs(bearing) <= 0.5 * fov).sum() for fov in FOV_DEG]
      ),
      distance_hist=_histogram(distance, DISTANCE_EDGES_M),
      bearing_hist=_histogram(bearing, BEARING_EDGES_DEG),
      track_lengths=track_lengths,
      faces_per_frame=np.bincount(raw.face_frame, minlength=frames),
      active_faces=int((status > 0.5).sum()),
      ego_speed=ego_speeds(raw.frames),
      timestamp_gaps=l5_zarr.count_timestamp_gaps(raw.frames),
  )


def _histogram(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
  """Counts of (n,) values per bin of edges (B + 1,); beyond the edges counts
  in the first or last bin."""
  clipped = np.clip(values, edges[0], np.nextafter(edges[-1], -np.inf))
  return np.histogram(clipped, bins=edges)[0]


def _spread(values: np.ndarray) -> dict[str, float]:
  """Mean, median, 10th and 90th percentile and max of (n,) values (zeros
  when empty)."""
  if not len(values):
    return {"mean": 0.0, "median": 0.0, "p10": 0.0, "p90": 0.0, "max": 0.0}
  p10, p90 = np.percentile(values, [10, 90])
  return {
      "mean": float(values.mean()),
      "median": float(np.median(values)),
      "p10": float(p10),
      "p90": float(p90),
      "max": float(values.max()),
  }


def _track_summary(lengths: np.ndarray, num_scenes: int) -> dict:
  summary = {
      "tracks": int(len(lengths)),
      "per_scene": _fraction(len(lengths), num_scenes),
      "mean_frames": float(lengths.mean()) if len(lengths) else 0.0,
  }
  for q in TRACK_PERCENTILES:
    summary[f"p{q}_frames"] = (
        float(np.percentile(lengths, q)) if len(lengths) else 0.0
    )
  return summary


def _fraction(count, total) -> float:
  return float(count) / float(total) if total else 0.0


def _speed_summary(speed: np.ndarray) -> dict[str, float]:
  summary = {"mean": float(speed.mean()) if len(speed) else 0.0}
  for q in SPEED_PERCENTILES:
    summary[f"p{q}"] = float(np.percentile(speed, q)) if len(speed) else 0.0
  summary["max"] = float(speed.max()) if len(speed) else 0.0
  summary["stopped_fraction"] = _fraction(
      (speed < STOPPED_SPEED_MPS).sum(), len(speed)
  )
  return summary


def _length_summary(
    lengths: np.ndarray, options: l5_zarr.SceneReadOptions
) -> dict:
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


def summarize(
    facts: list[SceneFacts],
    road_map: rm.RoadMap,
    options: l5_zarr.SceneReadOptions,
) -> dict:
  """The dataset summary (JSON-ready nested dict) of per-scene facts."""
  lengths = np.array([f.num_frames for f in facts], np.int64)
  joined = {
      name: np.concatenate([getattr(f, name) for f in facts])
      if facts
      else np.zeros((0,))
      for name in (
          "rows_per_frame",
          "kept_per_frame",
          "faces_per_frame",
          "ego_speed",
      )
  }
  frames = int(lengths.sum())
  kept = int(joined["kept_per_frame"].sum())
  labels = sum(
      (f.label_counts for f in facts), np.zeros(len(structs.L5_LABELS))
  )
  within = sum((f.within_band for f in facts), np.zeros(len(DISTANCE_BANDS_M)))
  in_fov = sum((f.within_fov for f in facts), np.zeros(len(FOV_DEG)))
  total = lambda name, edges: sum(
      (getattr(f, name) for f in facts), np.zeros(len(edges) - 1, np.int64)
  )
  track_lengths = (
      np.concatenate([f.track_lengths for f in facts])
      if facts
      else np.zeros(0, np.int64)
  )
  faces = int(joined["faces_per_frame"].sum())
  return {
      "scenes": len(facts),
      "frames": frames,
      "hours": frames / structs.FRAMES_PER_HOUR,
      "agents": {
          "rows": int(joined["rows_per_frame"].sum()),
          "kept_rows": kept,
          "label_threshold": options.label_threshold,
          **{
              key: sum(f.skipped[key] for f in facts)
              for key in (
                  "rows_nonfinite",
                  "rows_bad_extent",
                  "rows_below_threshold",
              )
          },
          "frames_without_agents": int((joined["rows_per_frame"] == 0).sum()),
          "per_frame_before_filter": _spread(joined["rows_per_frame"]),
          "per_frame_after_filter": _spread(joined["kept_per_frame"]),
      },
      "labels_of_kept_agents": {
          structs.L5_LABELS[i]: int(labels[i])
          for i in np.argsort(-labels, kind="stable")
          if labels[i] > 0
      },
      "label_shares_of_kept_agents": {
          structs.L5_LABELS[i]: _fraction(labels[i], kept)
          for i in np.argsort(-labels, kind="stable")
          if labels[i] > 0
      },
      "kept_agents_within": {
          f"{band:g}m": _fraction(count, kept)
          for band, count in zip(DISTANCE_BANDS_M, within)
      },
      "kept_agents_in_fov": {
          f"{fov:g}deg": _fraction(count, kept)
          for fov, count in zip(FOV_DEG, in_fov)
      },
      "kept_tracks": _track_summary(track_lengths, len(facts)),
      "traffic_light_faces": {
          "rows": faces,
          "per_frame_mean": _fraction(faces, frames),
          "active_fraction": _fraction(
              sum(f.active_faces for f in facts), faces
          ),
      },
      "ego_speed_mps": _speed_summary(joined["ego_speed"]),
      "scene_length": {
          **_length_summary(lengths, options),
          "timestamp_gaps": sum(f.timestamp_gaps for f in facts),
      },
      "map": map_summary(road_map),
      "distributions": {
          "distance_edges_m": DISTANCE_EDGES_M.tolist(),
          "distance_counts": total("distance_hist", DISTANCE_EDGES_M).tolist(),
          "bearing_edges_deg": BEARING_EDGES_DEG.tolist(),
          "bearing_counts": total("bearing_hist", BEARING_EDGES_DEG).tolist(),
          "speed_edges_mps": SPEED_EDGES_MPS.tolist(),
          "speed_counts": _histogram(
              joined["ego_speed"], SPEED_EDGES_MPS
          ).tolist(),
      },
  }


def expert_event_rates(
    zarr_path: str, hours: float, num_scenes: int
) -> dict[str, float] | None:
  """Events per hour of driving from `expert_events.json` beside a zarr.

  Every whole-number field of a scene's events is an event count (the
  synthetic expert's `expert.scene_events`); only the first `num_scenes`
  scenes (those described) count. None when there is no such file.
  """
  path = os.path.join(os.path.dirname(os.path.abspath(zarr_path)), EVENTS_FILE)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    events = json.load(f)
  if not isinstance(events, list):
    raise ValueError(
        f"{path}: expected a list of per-scene events, got "
        f"{type(events).__name__}"
    )
  totals: dict[str, float] = {}
  for scene in events[:num_scenes]:
    for name, value in scene.items():
      if isinstance(value, int) and not isinstance(value, bool):
        totals[name] = totals.get(name, 0) + value
  return {name: _fraction(count, hours) for name, count in totals.items()}


def describe_source(
    source,
    options: l5_zarr.SceneReadOptions,
    max_scenes: int | None = None,
    progress: bool = True,
) -> dict:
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
  count = (
      source.num_scenes
      if max_scenes is None
      else min(max_scenes, source.num_scenes)
  )
  facts = [
      scene_facts(source.raw_scene(i), options.label_threshold)
      for i in tqdm.trange(
          count, desc="describe", unit="scene", disable=not progress
      )
  ]
  summary = {"path": source.path, **summarize(facts, source.road_map, options)}
  rates = expert_event_rates(source.path, summary["hours"], count)
  if rates is not None:
    summary["expert_events_per_hour"] = rates
  return summary


def _format_value(value) -> str:
  if isinstance(value, float):
    return f"{value:.4g}"
  return str(value)


_NOT_TABULATED = ("distributions",)


def format_summary(summary: dict) -> str:
  """The summary as an aligned two-column table, one block per section
  (the distributions left out)."""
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
    if key not in _NOT_TABULATED:
      emit(key, value, 0)
  return "\n".join(lines)


def format_comparison(summaries: dict[str, dict]) -> str:
  """Summaries {name: summary} side by side: one row per statistic any of
  them has ("-" where another lacks it), the distributions left out."""
  names = list(summaries)
  leaves = {
      name: config_identity.flatten(
          {k: v for k, v in summary.items() if k not in _NOT_TABULATED}
      )
      for name, summary in summaries.items()
  }
  rows = list(dict.fromkeys(key for name in names for key in leaves[name]))
  width = max(len(row) for row in rows) if rows else 10
  columns = [max(len(name), 12) for name in names]
  if "path" in rows:  # paths are long: listed above the table
    rows.remove("path")
  lines = [f"{name}: {summaries[name].get('path', '')}" for name in names]
  lines.append(
      f"{'statistic':<{width}}  "
      + "  ".join(f"{name:>{c}}" for name, c in zip(names, columns))
  )
  for row in rows:
    cells = [
        _format_value(leaves[name][row]) if row in leaves[name] else "-"
        for name in names
    ]
    lines.append(
        f"{row:<{width}}  "
        + "  ".join(f"{cell:>{c}}" for cell, c in zip(cells, columns))
    )
  return "\n".join(lines)
