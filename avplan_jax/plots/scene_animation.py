"""Reads a scene of an L5-layout dataset into a `plots.animation.SceneView`.

The zarr records and `road_map.json` as every consumer of the data sees them;
a synthetic dataset adds its buildings, rebuilt from the city's seed in
`synthetic.json` (the map on disk holds only what the planner sees).
"""

from __future__ import annotations

import json
import os

import numpy as np

from avplan_jax.data import datasets
from avplan_jax.data import l5_zarr
from avplan_jax.data import road_map as rm
from avplan_jax.plots import animation
from avplan_jax.synthetic.city import city_builder
from avplan_jax.synthetic.city import city_map as cm

_SYNTHETIC_INFO = "synthetic.json"  # `generate.INFO_FILE`


def synthetic_buildings(folder: str) -> np.ndarray:
  """(NB, 4, 2) building footprints of a synthetic dataset's city, rebuilt
  from the map seed and size in its `synthetic.json` (the map on disk holds
  only what the planner sees); none (0, 4, 2) for other data."""
  path = os.path.join(folder, _SYNTHETIC_INFO)
  if not os.path.exists(path):
    return np.zeros((0, 4, 2))
  with open(path) as f:
    info = json.load(f)
  # JSON gives lists where the parameters hold tuples (ranges).
  params = cm.MapParams(
      **{
          k: tuple(v) if isinstance(v, list) else v
          for k, v in info["map_params"].items()
      }
  )
  return city_builder.generate_city_map(
      info["map_seed"], params
  ).building_corners


def load_scene(folder: str, scene_index: int) -> animation.SceneView:
  """Reads scene `scene_index` of the dataset in `folder` (zarr + map).

  Through the L5 reader, so a damaged chunk is a one-line `DamagedChunkError`
  naming the chunk and the scene, not a blosc crash or traceback.
  """
  dataset = l5_zarr.L5ZarrDataset(datasets.find_zarr(folder))
  if not 0 <= scene_index < dataset.num_scenes:
    raise ValueError(
        f"{folder}: scene {scene_index} out of range "
        f"[0, {dataset.num_scenes})"
    )
  raw = dataset.read_raw_scene(scene_index)
  # Each frame's rows: the reader returns them in frame order with their frame.
  agent_counts = np.bincount(raw.agent_frame, minlength=raw.num_frames)
  face_counts = np.bincount(raw.face_frame, minlength=raw.num_frames)
  map_path = os.path.join(folder, rm.ROAD_MAP_FILE)
  road = (
      rm.load_road_map(map_path)
      if os.path.exists(map_path)
      else (rm.empty_road_map())
  )
  return animation.SceneView(
      frames=raw.frames,
      agents=np.split(raw.agents, np.cumsum(agent_counts)[:-1]),
      faces=np.split(raw.faces, np.cumsum(face_counts)[:-1]),
      road_map=road,
      buildings=synthetic_buildings(folder),
  )
