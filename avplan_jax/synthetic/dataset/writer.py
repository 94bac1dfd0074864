"""Writes L5-layout zarr datasets, block by block, resumably.

The layout is the published one (`l5_format`): a zarr-2 group with the record
arrays `scenes`, `frames`, `agents` and `traffic_light_faces`, blosc-lz4 chunks,
half-open index intervals into the next array. Blocks of scenes are appended with
their intervals shifted by the rows already written. `truncate` cuts the arrays
back to lengths recorded after a complete block (a resumed run starts there), and
rewrites the last partial chunk so that no bytes of the interrupted block remain:
a resumed dataset is byte-identical to one written in one go.
"""

from __future__ import annotations

import contextlib
import os

import numcodecs
from numcodecs import blosc
import zarr

from avplan_jax.data import l5_format
from avplan_jax.data import conventions
from avplan_jax.synthetic.perception import perception

_COMPRESSOR = numcodecs.Blosc(
    cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE
)
_LABEL_NAMES = [
    "PERCEPTION_LABEL_" + name for name in conventions.L5_LABELS[:-1]
] + ["AVRESEARCH_LABEL_DONTCARE"]


@contextlib.contextmanager
def _single_threaded_blosc():
  """Blosc compresses with threads by default, and its output then varies from
  run to run (the decoded data does not); one thread makes chunks reproducible.
  """
  previous = blosc.use_threads
  blosc.use_threads = False
  try:
    yield
  finally:
    blosc.use_threads = previous


class L5ZarrWriter:
  """Appends `perception.Records` blocks to a zarr dataset at `path`."""

  def __init__(self, path: str):
    self.path = path
    if os.path.exists(path):
      self.group = zarr.open_group(path, mode="r+")
      missing = [a for a in l5_format.ARRAY_DTYPES if a not in self.group]
      if missing:
        raise ValueError(f"{path}: not an L5 zarr dataset (missing {missing})")
    else:
      self.group = zarr.open_group(path, mode="w")
      self.group.attrs["format_version"] = 2
      self.group.attrs["labels"] = _LABEL_NAMES
      for name, dtype in l5_format.ARRAY_DTYPES.items():
        self.group.create_dataset(
            name,
            shape=(0,),
            chunks=(l5_format.WRITE_CHUNKS[name],),
            dtype=dtype,
            compressor=_COMPRESSOR,
        )

  def lengths(self) -> dict[str, int]:
    return {
        name: int(self.group[name].shape[0]) for name in l5_format.ARRAY_DTYPES
    }

  def append(self, records: perception.Records) -> None:
    """Appends a block whose intervals start at 0, shifting them into place."""
    lengths = self.lengths()
    scenes = records.scenes.copy()
    scenes["frame_index_interval"] += lengths["frames"]
    frames = records.frames.copy()
    frames["agent_index_interval"] += lengths["agents"]
    frames["traffic_light_faces_index_interval"] += lengths[
        "traffic_light_faces"
    ]
    # Children first: a reader never sees an interval pointing past the end.
    with _single_threaded_blosc():
      self.group["agents"].append(records.agents)
      self.group["traffic_light_faces"].append(records.faces)
      self.group["frames"].append(frames)
      self.group["scenes"].append(scenes)

  def truncate(self, lengths: dict[str, int]) -> None:
    """Cuts every array back to `lengths`, leaving clean chunks (see module)."""
    for name, length in lengths.items():
      array = self.group[name]
      if array.shape[0] < length:
        raise ValueError(
            f"{self.path}/{name}: has {array.shape[0]} rows, "
            f"cannot resume at {length}"
        )
      chunk = array.chunks[0]
      last_start = (length // chunk) * chunk
      tail = array[last_start:length]
      array.resize(last_start)  # drops the partial chunk and everything after
      array.resize(length)
      if length > last_start:
        with _single_threaded_blosc():
          array[last_start:length] = tail
