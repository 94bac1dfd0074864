"""Fixed-shape, padded, masked data model shared by every stage of the project.

Conventions (see also the README):

* Units are metres, seconds and radians. Yaw is counter-clockwise from +x.
* The *scene frame* is the dataset's world frame translated by ``SceneLog.origin``
  (the ego position at the scene's first frame), so that float32 keeps centimetre
  precision; it is not rotated.
* The *ego frame* of a sample has the ego at the origin, +x forward, +y to the left.
* Time runs at 10 Hz. History arrays are indexed by "frames ago": index 0 is the
  current frame, index k is k frames before it (l5kit's convention). Future arrays
  are indexed 0..T-1 for t+1..t+T.
* Every padded entry has a validity mask; padded values are zeros and must never be
  read without their mask.

All structs are ``flax.struct.dataclass`` pytrees, so they pass through ``jit``,
``vmap`` and ``lax.scan``; every field accepts arbitrary leading batch dimensions
written ``...`` below.
"""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp
import numpy as np

# The dataset's constants live in a JAX-free module; the data model
# re-exports them so that `structs.FRAME_RATE_HZ` and the like keep working.
from avplan_jax.data.conventions import EGO_HEIGHT_M as EGO_HEIGHT_M
from avplan_jax.data.conventions import EGO_LENGTH_M as EGO_LENGTH_M
from avplan_jax.data.conventions import EGO_WIDTH_M as EGO_WIDTH_M
from avplan_jax.data.conventions import FRAME_RATE_HZ as FRAME_RATE_HZ
from avplan_jax.data.conventions import FRAMES_PER_HOUR as FRAMES_PER_HOUR
from avplan_jax.data.conventions import L5_KEPT_LABELS as L5_KEPT_LABELS
from avplan_jax.data.conventions import L5_LABEL_INDEX as L5_LABEL_INDEX
from avplan_jax.data.conventions import L5_LABELS as L5_LABELS
from avplan_jax.data.conventions import LaneLightState as LaneLightState


@flax.struct.dataclass
class MapPolylines:
  """Map elements as padded polylines, in the frame of the struct that holds them.

  Lanes are stored as chunks of at most P points (long lanes are split), so that
  "the lanes near a pose" is a fixed-size top-k over chunks. Left and right
  boundaries are resampled to the same P points; the centreline is their mean.

  Attributes:
    lane_left: (..., L, P, 2) left boundary points [m].
    lane_right: (..., L, P, 2) right boundary points [m].
    lane_valid: (..., L, P) bool, point validity (a chunk's valid points are a
      prefix; a chunk with no valid point is padding).
    lane_state: (..., L) int32 `LaneLightState` of the lane. In a `SceneLog` this
      is the state at frame 0 and the per-frame states live in
      `SceneLog.lane_state`; in a `Sample` it is the state at the current frame.
    crosswalk: (..., C, Q, 2) crosswalk polygon vertices [m].
    crosswalk_valid: (..., C, Q) bool vertex validity (a prefix).
  """

  lane_left: np.ndarray
  lane_right: np.ndarray
  lane_valid: np.ndarray
  lane_state: np.ndarray
  crosswalk: np.ndarray
  crosswalk_valid: np.ndarray

  @property
  def lane_centre(self):
    """(..., L, P, 2) lane centreline points [m]."""
    return 0.5 * (self.lane_left + self.lane_right)

  @property
  def lane_exists(self):
    """(..., L) bool: the chunk holds at least one point."""
    return self.lane_valid[..., 0]

  @property
  def crosswalk_exists(self):
    """(..., C) bool: the crosswalk holds at least one vertex."""
    return self.crosswalk_valid[..., 0]


@flax.struct.dataclass
class SceneLog:
  """One scene: ego poses, agent tracks and lane light states over F frames.

  Positions are in the scene frame (world frame minus `origin`). Agents are padded
  tracks: slot a holds the same track (id `agent_track_id[a]`) in every frame, so
  per-track quantities are indexed by slot.

  Attributes:
    scene_index: (...) int32 index of the scene in its dataset.
    origin: (..., 2) float64 world position of the scene frame's origin [m].
    num_frames: (...) int32 number of real frames (<= F; the rest is padding).
    ego_xy: (..., F, 2) ego centre [m].
    ego_yaw: (..., F) ego heading [rad].
    agent_xy: (..., F, A, 2) agent centroids [m].
    agent_yaw: (..., F, A) agent headings [rad].
    agent_extent: (..., F, A, 2) agent (length, width) [m].
    agent_velocity: (..., F, A, 2) agent velocity in the scene frame [m/s].
    agent_label: (..., F, A) int32 argmax of the 17 L5 label probabilities.
    agent_label_prob: (..., F, A) float32 probability of `agent_label`.
    agent_track_id: (..., A) int32 track id (unique within a scene; -1 padding).
    agent_valid: (..., F, A) bool: the track is observed at that frame and passed
      the label filter.
    map: `MapPolylines` of the map around the scene's ego path, scene frame.
    lane_state: (..., F, L) int32 `LaneLightState` of each lane chunk per frame.
  """

  scene_index: np.ndarray
  origin: np.ndarray
  num_frames: np.ndarray
  ego_xy: np.ndarray
  ego_yaw: np.ndarray
  agent_xy: np.ndarray
  agent_yaw: np.ndarray
  agent_extent: np.ndarray
  agent_velocity: np.ndarray
  agent_label: np.ndarray
  agent_label_prob: np.ndarray
  agent_track_id: np.ndarray
  agent_valid: np.ndarray
  map: MapPolylines
  lane_state: np.ndarray

  @property
  def frame_valid(self):
    """(..., F) bool: the frame is real (not padding)."""
    frames = jnp.arange(self.ego_yaw.shape[-1])
    return frames < jnp.asarray(self.num_frames)[..., None]


@flax.struct.dataclass
class Sample:
  """One frame of one scene with its history and future, in the ego frame.

  The ego frame is the ego pose at the current frame (or, in closed loop and under
  perturbation, the simulated/perturbed ego pose): origin at the ego centre, +x
  forward, +y left. History index 0 is the current frame.

  Attributes:
    scene_index: (...) int32 scene of the sample (keys per-track noise).
    frame_index: (...) int32 current frame within the scene.
    ego_pose: (..., 3) (x, y, yaw) of this ego frame in the scene frame.
    ego_extent: (..., 2) ego (length, width) [m].
    ego_history_xy: (..., H+1, 2) past ego centres [m].
    ego_history_yaw: (..., H+1) past ego headings [rad].
    ego_history_valid: (..., H+1) bool (false before the scene starts).
    ego_future_xy: (..., T, 2) expert future centres, the training target [m].
    ego_future_yaw: (..., T) expert future headings [rad].
    ego_future_valid: (..., T) bool (false past the scene's end).
    agent_xy: (..., N, H+1, 2) agent centroids over the history [m].
    agent_yaw: (..., N, H+1) agent headings [rad].
    agent_extent: (..., N, 2) agent (length, width) at its latest observation [m].
    agent_velocity: (..., N, 2) agent velocity at its latest observation, ego
      frame axes [m/s].
    agent_label: (..., N) int32 L5 label index at its latest observation.
    agent_track_id: (..., N) int32 track id (-1 for padding).
    agent_valid: (..., N, H+1) bool observed at that history frame.
    agent_future_xy: (..., N, T, 2) agent centroids over the future [m].
    agent_future_yaw: (..., N, T) agent headings over the future [rad].
    agent_future_valid: (..., N, T) bool.
    map: `MapPolylines` near the ego (M lane chunks, C crosswalks), ego frame,
      `lane_state` at the current frame.
  """

  scene_index: np.ndarray
  frame_index: np.ndarray
  ego_pose: np.ndarray
  ego_extent: np.ndarray
  ego_history_xy: np.ndarray
  ego_history_yaw: np.ndarray
  ego_history_valid: np.ndarray
  ego_future_xy: np.ndarray
  ego_future_yaw: np.ndarray
  ego_future_valid: np.ndarray
  agent_xy: np.ndarray
  agent_yaw: np.ndarray
  agent_extent: np.ndarray
  agent_velocity: np.ndarray
  agent_label: np.ndarray
  agent_track_id: np.ndarray
  agent_valid: np.ndarray
  agent_future_xy: np.ndarray
  agent_future_yaw: np.ndarray
  agent_future_valid: np.ndarray
  map: MapPolylines

  @property
  def agent_exists(self):
    """(..., N) bool: the slot holds an agent seen at some history frame."""
    return self.agent_valid.any(axis=-1)
