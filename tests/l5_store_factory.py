"""Small hand-made L5 zarr stores (l5_format dtypes, zarr 2) for reader tests.

World layout of `scene_records`: in every scene the ego starts at (100, 200) and
drives along +x at 1 m per frame (yaw 0). Agent k (track id k + 1) sits at
(x_ego + 10 (k + 1), 203) with extent (4, 2, 1.5), a CAR with probability 1. Face
"f0" of light "L0" is ACTIVE on even frames and INACTIVE on odd ones.
"""

import dataclasses

import numcodecs
import numpy as np
import zarr

from avplan_jax.data import l5_format
from avplan_jax.data import l5_zarr
from avplan_jax.data import structs
from configs import base

EGO_START = (100.0, 200.0)
AGENT_Y = 203.0


def read_options(**changes) -> l5_zarr.SceneReadOptions:
  """configs/base.py's `SceneReadOptions`, with `changes` to some fields."""
  options = l5_zarr.SceneReadOptions.from_config(base.get_config().data)
  return dataclasses.replace(options, **changes)


def scene_records(frames_per_scene=(5,), agents_per_frame=2, faces_per_frame=1):
  """{array name: records} of scenes with the layout in the module docstring."""
  total = sum(frames_per_scene)
  scenes = np.zeros(len(frames_per_scene), l5_format.SCENE_DTYPE)
  ends = np.cumsum(frames_per_scene)
  scenes["frame_index_interval"] = np.stack([ends - frames_per_scene, ends], -1)
  scenes["host"] = "host-test"

  local = np.concatenate([np.arange(n) for n in frames_per_scene])
  frames = np.zeros(total, l5_format.FRAME_DTYPE)
  frames["timestamp"] = np.arange(total) * l5_format.TIMESTAMP_STEP_NS
  agent_ends = (np.arange(total) + 1) * agents_per_frame
  frames["agent_index_interval"] = np.stack(
      [agent_ends - agents_per_frame, agent_ends], -1
  )
  face_ends = (np.arange(total) + 1) * faces_per_frame
  frames["traffic_light_faces_index_interval"] = np.stack(
      [face_ends - faces_per_frame, face_ends], -1
  )
  frames["ego_translation"][:, 0] = EGO_START[0] + local
  frames["ego_translation"][:, 1] = EGO_START[1]
  frames["ego_rotation"] = np.eye(3)

  agents = np.zeros(total * agents_per_frame, l5_format.AGENT_DTYPE)
  slot = np.tile(np.arange(agents_per_frame), total)
  agent_local = np.repeat(local, agents_per_frame)
  agents["centroid"][:, 0] = EGO_START[0] + agent_local + 10.0 * (slot + 1)
  agents["centroid"][:, 1] = AGENT_Y
  agents["extent"] = (4.0, 2.0, 1.5)
  agents["track_id"] = slot + 1
  agents["label_probabilities"][:, structs.L5_LABEL_INDEX["CAR"]] = 1.0

  faces = np.zeros(total * faces_per_frame, l5_format.TL_FACE_DTYPE)
  faces["face_id"] = "f0"
  faces["traffic_light_id"] = "L0"
  active = np.repeat(local % 2 == 0, faces_per_frame)
  faces["traffic_light_face_status"][:, 0] = active
  faces["traffic_light_face_status"][:, 1] = ~active
  return {
      "scenes": scenes,
      "frames": frames,
      "agents": agents,
      "traffic_light_faces": faces,
  }


def write_store(path, records, chunks=None, dtypes=None):
  """Writes `records` as a zarr 2 group at `path` (blosc-lz4, like the L5 data).

  Args:
    path: the `.zarr` directory to create.
    records: {array name: 1-D records}; arrays left out are not written.
    chunks: {array name: chunk length}, default one chunk per array.
    dtypes: {array name: dtype} overriding the stored dtype (bad-input tests).

  Returns:
    `path` as a string.
  """
  group = zarr.open_group(str(path), mode="w")
  compressor = numcodecs.Blosc(
      cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE
  )
  for name, values in records.items():
    dtype = (dtypes or {}).get(name, values.dtype)
    length = (chunks or {}).get(name, max(1, len(values)))
    group.create_dataset(
        name,
        data=values.astype(dtype),
        chunks=(length,),
        dtype=dtype,
        compressor=compressor,
    )
  return str(path)
