"""Reads a scene of an L5-layout dataset into a `plots.animation.SceneView`.

The zarr records and `road_map.json` as every consumer of the data sees them;
a synthetic dataset adds its buildings, rebuilt from the city's seed in
`synthetic.json` (the map on disk holds only what the planner sees).
"""

from __future__ import annotations

import json
import os

import numpy as np
import zarr

from avplan_jax.data import datasets
from avplan_jax.data import road_map as rm
from avplan_jax.plots import animation
from avplan_jax.synthetic import city_builder
from avplan_jax.synthetic import city_map as cm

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
  """Reads scene `scene_index` of the dataset in `folder` (zarr + map)."""
  group = zarr.open_group(datasets.find_zarr(folder), mode="r")
  scenes = group["scenes"]
  if not 0 <= scene_index < scenes.shape[0]:
    raise ValueError(
        f"{folder}: scene {scene_index} out of range " f"[0, {scenes.shape[0]})"
    )
  start, end = scenes[scene_index]["frame_index_interval"]
  frames = group["frames"][start:end]
  a0, a1 = (
      frames["agent_index_interval"][0, 0],
      frames["agent_index_interval"][-1, 1],
  )
  f0 = frames["traffic_light_faces_index_interval"][0, 0]
  f1 = frames["traffic_light_faces_index_interval"][-1, 1]
  agents, faces = group["agents"][a0:a1], group["traffic_light_faces"][f0:f1]
  map_path = os.path.join(folder, rm.ROAD_MAP_FILE)
  road = (
      rm.load_road_map(map_path)
      if os.path.exists(map_path)
      else (rm.empty_road_map())
  )
  return animation.SceneView(
      frames=frames,
      agents=[
          agents[s - a0 : e - a0] for s, e in frames["agent_index_interval"]
      ],
      faces=[
          faces[s - f0 : e - f0]
          for s, e in frames["traffic_light_faces_index_interval"]
      ],
      road_map=road,
      buildings=synthetic_buildings(folder),
  )
