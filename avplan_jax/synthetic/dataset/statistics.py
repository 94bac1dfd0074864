"""Figures that describe a generated dataset (quoted in the project's notes).

`dataset_statistics(folder)` reads the L5 zarr and `expert_events.json` of a
dataset written by `generate.generate_dataset` and returns plain numbers:
agents per frame, how close they are to the ego, the label mix, the ego's speed
distribution and how often the expert brakes for a lead vehicle, stops at a
light, yields to a pedestrian or to cross traffic, turns (left, unprotected
left, right), merges into a major road's traffic and changes lanes.
"""

from __future__ import annotations

import json
import os

import numpy as np

from avplan_jax.data import l5_zarr
from avplan_jax.data import conventions
from avplan_jax.synthetic.dataset import generate

DISTANCE_BANDS_M = (20.0, 40.0, 60.0)
SPEED_BINS_MPS = (0.0, 0.3, 2.0, 5.0, 8.0, 11.0, 14.0, np.inf)
EVENT_NAMES = (
    "brake_for_leader",
    "stop_at_light",
    "stop_at_stop_sign",
    "yield_at_junction",
    "yield_to_pedestrian",
    "left_turn",
    "unprotected_left_turn",
    "right_turn",
    "merge",
    "lane_change",
)


def _ego_speed(frames: np.ndarray, scene_intervals: np.ndarray) -> np.ndarray:
  """(n,) ego speeds [m/s] from consecutive frames within scenes."""
  speeds = []
  for start, end in scene_intervals:
    xy = frames["ego_translation"][start:end, :2]
    dt = np.diff(frames["timestamp"][start:end]) * 1e-9
    speeds.append(np.linalg.norm(np.diff(xy, axis=0), axis=1) / dt)
  return np.concatenate(speeds) if speeds else np.zeros(0)


def agent_statistics(
    frames: np.ndarray, agents: np.ndarray, threshold: float = 0.5
) -> dict:
  """Per-frame counts, distance bands and label mix of agent rows.

  Args:
    frames: (F,) FRAME_DTYPE records; agents: (R,) AGENT_DTYPE records they
      index (intervals relative to agents[0]).
    threshold: the label filter (sum of CAR..ANIMAL probabilities > threshold).
  """
  intervals = (
      frames["agent_index_interval"] - frames["agent_index_interval"][0, 0]
  )
  counts = intervals[:, 1] - intervals[:, 0]
  frame_of_row = np.repeat(np.arange(len(frames)), counts)
  probs = agents["label_probabilities"]
  kept = probs[:, conventions.L5_KEPT_LABELS].sum(axis=1) > threshold
  ego = frames["ego_translation"][frame_of_row, :2]
  distance = np.linalg.norm(agents["centroid"] - ego, axis=1)
  kept_counts = np.bincount(frame_of_row[kept], minlength=len(frames))
  labels = np.argmax(probs, axis=1)
  mix = np.bincount(labels[kept], minlength=len(conventions.L5_LABELS))
  return {
      "agents_per_frame_mean": float(counts.mean()),
      "agents_per_frame_p10_p50_p90": [
          float(q) for q in np.percentile(counts, [10, 50, 90])
      ],
      "kept_agents_per_frame_mean": float(kept_counts.mean()),
      "fraction_rows_filtered": float(1.0 - kept.mean()) if len(kept) else 0.0,
      "max_distance_m": float(distance.max()) if len(distance) else 0.0,
      "fraction_kept_within_m": {
          f"{band:g}": float((distance[kept] < band).mean())
          if kept.any()
          else 0.0
          for band in DISTANCE_BANDS_M
      },
      "label_mix_kept": {
          conventions.L5_LABELS[i]: float(mix[i] / max(mix.sum(), 1))
          for i in np.flatnonzero(mix)
      },
  }


def speed_statistics(speed: np.ndarray) -> dict:
  """Mean, percentiles and a histogram of ego speeds (n,) [m/s]."""
  hist, _ = np.histogram(speed, bins=np.array(SPEED_BINS_MPS))
  names = [
      f"{lo:g}-{hi:g}"
      for lo, hi in zip(SPEED_BINS_MPS[:-1], SPEED_BINS_MPS[1:])
  ]
  return {
      "ego_speed_mean": float(speed.mean()),
      "ego_speed_p10_p50_p90": [
          float(q) for q in np.percentile(speed, [10, 50, 90])
      ],
      "ego_speed_max": float(speed.max()),
      "ego_fraction_standing": float((speed < 0.3).mean()),
      "ego_speed_histogram": dict(zip(names, (hist / len(speed)).tolist())),
  }


def event_statistics(events: list[dict], hours: float) -> dict:
  """Expert events per hour of driving and the share of scenes with each."""
  out = {}
  for name in EVENT_NAMES:
    # (Datasets written before an event kind was logged count none of it.)
    counts = np.array([e.get(name, 0) for e in events])
    out[name] = {
        "per_hour": float(counts.sum() / hours),
        "fraction_of_scenes": float((counts > 0).mean()),
    }
  reasons = events[0]["frames_by_reason"].keys() if events else ()
  out["frames_by_reason"] = {
      r: float(np.mean([e["frames_by_reason"][r] for e in events]))
      for r in reasons
  }
  return out


def dataset_statistics(folder: str, max_scenes: int | None = None) -> dict:
  """All of the above for the dataset in `folder` (first `max_scenes` scenes)."""
  zarr_path = os.path.join(folder, generate.ZARR_NAME)
  if not os.path.isdir(zarr_path):
    raise FileNotFoundError(
        f"{folder}: no {generate.ZARR_NAME} (not a " "synthetic dataset folder)"
    )
  # The checked reader: damaged chunks are one-line errors, not blosc crashes.
  arrays = l5_zarr.open_l5_group(zarr_path)
  scenes = l5_zarr.read_rows(
      arrays["scenes"], 0, arrays["scenes"].shape[0], zarr_path
  )
  if max_scenes is not None:
    scenes = scenes[:max_scenes]
  last_frame = int(scenes["frame_index_interval"][-1, 1])
  frames = l5_zarr.read_rows(arrays["frames"], 0, last_frame, zarr_path)
  agents = l5_zarr.read_rows(
      arrays["agents"], 0, int(frames["agent_index_interval"][-1, 1]), zarr_path
  )
  hours = last_frame / conventions.FRAMES_PER_HOUR
  stats = {"scenes": int(len(scenes)), "frames": last_frame, "hours": hours}
  stats.update(agent_statistics(frames, agents))
  stats.update(
      speed_statistics(_ego_speed(frames, scenes["frame_index_interval"]))
  )
  events_path = os.path.join(folder, generate.EVENTS_FILE)
  if os.path.exists(events_path):
    with open(events_path) as f:
      events = json.load(f)[: len(scenes)]
    stats["expert_events"] = event_statistics(events, hours)
  return stats
