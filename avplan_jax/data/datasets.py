"""Scene sources: where scene logs come from.

`open_scene_source(path, config)` opens an L5-layout dataset (the real L5 data, or
the synthetic world written in the same layout) together with the map found beside
it, behind the small `SceneSource` protocol that ingest, evaluation and
`describe` use.
"""

from __future__ import annotations

import dataclasses
import glob
import os
from typing import Protocol

from absl import logging

from avplan_jax.data import l5_zarr
from avplan_jax.data import road_map as rm
from avplan_jax.data import structs

SEMANTIC_MAP_FILE = "semantic_map.pb"
META_FILE = "meta.json"


class SceneSource(Protocol):
  """A dataset of scenes, read one scene at a time.

  Every source the project reads is in the L5 layout, so besides the padded
  `SceneLog`s it can hand out a scene's raw records (`raw_scene`), which exact
  statistics (`describe`) work on.
  """

  path: str
  road_map: rm.RoadMap

  @property
  def num_scenes(self) -> int:
    ...

  def read_scene(self, index: int) -> structs.SceneLog:
    ...

  def scene_stats(self, index: int) -> dict[str, int]:
    ...

  def raw_scene(self, index: int) -> l5_zarr.RawScene:
    """All stored records of scene `index`, however long it is."""
    ...


@dataclasses.dataclass
class L5SceneSource:
  """`SceneSource` over one L5 zarr dataset and its map.

  Attributes:
    path: the `.zarr` directory.
    road_map: the map found beside it (empty if none).
    dataset: the reader.
  """

  path: str
  road_map: rm.RoadMap
  dataset: l5_zarr.L5ZarrDataset

  @property
  def num_scenes(self) -> int:
    return self.dataset.num_scenes

  def read_scene(self, index: int) -> structs.SceneLog:
    return self.dataset.read_scene(index)[0]

  def scene_stats(self, index: int) -> dict[str, int]:
    """Counters of scene `index` (see `l5_zarr`); reads it unless just read."""
    return dict(self.dataset.read_scene(index)[1])

  def raw_scene(self, index: int) -> l5_zarr.RawScene:
    """All raw records of scene `index` (not truncated to max_scene_frames)."""
    return self.dataset.read_raw_scene(index)


def find_zarr(path: str) -> str:
  """`path` if it is a `.zarr` directory, else the single `*.zarr` inside it."""
  path = os.fspath(path).rstrip(os.sep) or os.sep
  if not os.path.isdir(path):
    raise FileNotFoundError(f"{path}: no such dataset directory")
  if path.endswith(".zarr"):
    return path
  found = sorted(glob.glob(os.path.join(path, "*.zarr")))
  if len(found) != 1:
    raise ValueError(
        f"{path}: expected a .zarr directory or a folder holding exactly one "
        f"*.zarr, found {len(found)}: {[os.path.basename(f) for f in found]} "
        f"(entries: {sorted(os.listdir(path))[:20]})"
    )
  return found[0]


def find_road_map(folder: str) -> rm.RoadMap:
  """The map in `folder`: road_map.json, else semantic_map.pb + meta.json, else empty."""
  json_path = os.path.join(folder, rm.ROAD_MAP_FILE)
  if os.path.isfile(json_path):
    return rm.load_road_map(json_path)
  pb_path = os.path.join(folder, SEMANTIC_MAP_FILE)
  meta_path = os.path.join(folder, META_FILE)
  if os.path.isfile(pb_path) and os.path.isfile(meta_path):
    # Imported here: the protobuf reader is only needed for real L5 maps.
    from avplan_jax.data import l5_semantic_map  # pylint: disable=g-import-not-at-top

    return l5_semantic_map.read_semantic_map(pb_path, meta_path)
  if os.path.isfile(pb_path):
    logging.warning(
        "%s: %s found without %s (its world-to-ECEF transform); "
        "using an empty map",
        folder,
        SEMANTIC_MAP_FILE,
        META_FILE,
    )
  else:
    logging.warning(
        "%s: no %s or %s; using an empty map (no lanes, crosswalks "
        "or lights)",
        folder,
        rm.ROAD_MAP_FILE,
        SEMANTIC_MAP_FILE,
    )
  return rm.empty_road_map()


def open_scene_source(path, config) -> L5SceneSource:
  """Opens the L5-layout dataset at `path` and the map beside it.

  Args:
    path: a `.zarr` directory, or a folder holding exactly one `*.zarr`.
    config: the experiment config; `config.data` gives the padded sizes and the
      agent filter of the scene logs.

  Returns:
    An `L5SceneSource` (implements `SceneSource`).
  """
  zarr_path = find_zarr(path)
  road_map = find_road_map(os.path.dirname(os.path.abspath(zarr_path)))
  options = l5_zarr.SceneReadOptions.from_config(config.data)
  dataset = l5_zarr.L5ZarrDataset(zarr_path, options, road_map)
  return L5SceneSource(path=zarr_path, road_map=road_map, dataset=dataset)
