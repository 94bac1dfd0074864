"""Stacking unbatched `SceneLog`s into fixed-size batches for vmapped rollouts."""

from __future__ import annotations

from typing import Iterable, Iterator

import jax
import numpy as np

from avplan_jax.data import structs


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
