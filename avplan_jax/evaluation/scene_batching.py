"""Stacking unbatched `SceneLog`s into fixed-size batches for vmapped rollouts."""

from __future__ import annotations

from typing import Iterable, Iterator

import jax
import numpy as np

from avplan_jax.data import structs
from avplan_jax.evaluation import reactive_agents


def stack_scenes(scenes: list[structs.SceneLog]) -> structs.SceneLog:
  """Stacks S unbatched scenes of equal padded shapes into a (S, ...) `SceneLog`.

  Raises:
    ValueError: naming the field, the scene and the shapes when shapes differ.
  """
  if not scenes:
    raise ValueError("stack_scenes: no scene given")
  reference = jax.tree_util.tree_flatten_with_path(scenes[0])[0]
  for i, scene in enumerate(scenes[1:], start=1):
    leaves = jax.tree_util.tree_flatten_with_path(scene)[0]
    for (path, expected), (_, leaf) in zip(reference, leaves):
      if np.shape(expected) != np.shape(leaf):
        raise ValueError(
            f"stack_scenes: SceneLog{jax.tree_util.keystr(path)} of scene "
            f"{int(np.asarray(scene.scene_index))} (batch position {i}) has shape "
            f"{np.shape(leaf)}, the first scene's has {np.shape(expected)}; pad all "
            "scenes to the same frames/agents/lanes"
        )
  return jax.tree.map(
      lambda *leaves: np.stack([np.asarray(x) for x in leaves]), *scenes
  )


def batches(
    scenes: Iterable[structs.SceneLog], batch_size: int
) -> Iterator[tuple[structs.SceneLog, np.ndarray]]:
  """Yields (batch of `batch_size` scenes, (batch_size,) bool validity).

  The same (data, valid) pairs as the loader's `HostBatch`es: the last batch is
  filled up by repeating its last scene, flagged invalid, so that every batch
  has the same shape (one compilation).
  """
  if batch_size < 1:
    raise ValueError(f"batches: batch_size={batch_size} must be >= 1")
  pending = []
  for scene in scenes:
    pending.append(scene)
    if len(pending) == batch_size:
      yield stack_scenes(pending), np.ones(batch_size, bool)
      pending = []
  if pending:
    count = len(pending)
    yield (
        stack_scenes(pending + [pending[-1]] * (batch_size - count)),
        np.arange(batch_size) < count,
    )


def queues(
    batches: Iterable[tuple[structs.SceneLog, np.ndarray]],
    batches_per_queue: int,
) -> Iterator[tuple[structs.SceneLog, np.ndarray, int]]:
  """Groups (scenes (S, ...), valid (S,)) batches into queues of scenes.

  Yields (scenes (n S, ...), valid (n S,), batches in the queue): n =
  `batches_per_queue` consecutive batches, in order. The last queue is filled
  up to n S with copies of its last batch flagged invalid, so that every
  queue has one shape (one compilation).
  """
  if batches_per_queue < 1:
    raise ValueError(
        f"queues: batches_per_queue={batches_per_queue} must be >= 1"
    )

  def stacked(group):
    count = len(group)
    group = group + [(group[-1][0], np.zeros_like(group[-1][1]))] * (
        batches_per_queue - count
    )
    scenes = jax.tree.map(
        lambda *x: np.concatenate([np.asarray(a) for a in x]),
        *[g[0] for g in group],
    )
    return scenes, np.concatenate([np.asarray(g[1]) for g in group]), count

  group = []
  for batch in batches:
    group.append(batch)
    if len(group) == batches_per_queue:
      yield stacked(group)
      group = []
  if group:
    yield stacked(group)


def padded_size(used: int, smallest: int, size: int) -> int:
  """The slots kept of an axis of `size` slots of which the first `used` hold
  data: the least `smallest * 2**k` >= used, at most `size` (so that batches
  share a few shapes, i.e. compilations)."""
  kept = max(smallest, 1)
  while kept < used:
    kept *= 2
  return min(kept, size)


def trim_padding(
    scenes: structs.SceneLog, max_agents: int, max_lanes: int
) -> structs.SceneLog:
  """A batch of scenes (S, ...) without its trailing empty agent and lane slots.

  Scene records pad tracks to `data.max_scene_agents` and lane chunks to
  `data.max_scene_lanes` (the study's scenes fill < 20 % and < 50 % of them),
  and the closed loop pays per slot and step: reactive agents pair every agent
  with every other. Slots past the last one that is ever valid (in any frame of
  any scene of the batch) are dropped, down to `padded_size` with the sample's
  `max_agents` / `max_lanes` as the smallest size (lanes: at least the
  `reactive_agents.MAX_STOP_LINES` stop-line slots), so that picking the nearest
  agents and lanes sees as many slots as it keeps, reactive agents check as many
  stop-line slots, and every result is the same bit for bit (an empty slot is
  never picked over a valid one, and what it would add is masked out).

  Args:
    scenes: host `SceneLog` batched over S.
    max_agents, max_lanes: the `SampleShape`'s N and M.

  Returns:
    The scenes with agent axes (A) and lane axes (L) cut to the kept slots.
  """
  valid = np.asarray(scenes.agent_valid)  # (S, F, A)
  used_agents = valid.reshape(-1, valid.shape[-1]).any(0)
  lane_valid = np.asarray(scenes.map.lane_valid)  # (S, L, P)
  used_lanes = lane_valid.any(-1).reshape(-1, lane_valid.shape[-2]).any(0)

  def last_used(used):
    return int(np.nonzero(used)[0][-1]) + 1 if used.any() else 0

  agents = padded_size(last_used(used_agents), max_agents, valid.shape[-1])
  lanes = padded_size(
      last_used(used_lanes),
      max(max_lanes, reactive_agents.MAX_STOP_LINES),
      lane_valid.shape[-2],
  )
  agent_axis = lambda x: np.asarray(x)[..., :agents]
  per_frame_agent = lambda x: np.asarray(x)[:, :, :agents]
  lane_axis = lambda x: np.asarray(x)[:, :lanes]
  return scenes.replace(
      agent_xy=per_frame_agent(scenes.agent_xy),
      agent_yaw=agent_axis(scenes.agent_yaw),
      agent_extent=per_frame_agent(scenes.agent_extent),
      agent_velocity=per_frame_agent(scenes.agent_velocity),
      agent_label=agent_axis(scenes.agent_label),
      agent_label_prob=agent_axis(scenes.agent_label_prob),
      agent_track_id=agent_axis(scenes.agent_track_id),
      agent_valid=agent_axis(scenes.agent_valid),
      map=scenes.map.replace(
          lane_left=lane_axis(scenes.map.lane_left),
          lane_right=lane_axis(scenes.map.lane_right),
          lane_valid=lane_axis(scenes.map.lane_valid),
          lane_state=lane_axis(scenes.map.lane_state),
      ),
      lane_state=np.asarray(scenes.lane_state)[..., :lanes],
  )
