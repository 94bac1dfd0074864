"""Agent slots that the sensor models empty or fill, keeping the padding contract.

A slot is a track seen somewhere in the history window (`build_sample`); the
sensor models can take its history away (latency, missed detections), so such
a slot is turned into padding (`clear_unseen`), and they can add tracks (a
track's older fragment after an id switch, spurious boxes), which go into free
(padding) slots in order (`fill_free_slots`); candidates beyond the free slots
are dropped, as `build_sample` keeps at most N agents.

Unbatched (one sample's N slots); the caller vmaps. Both are `jnp.where`s that
are all-false when there is nothing to clear or fill, so they are then the
identity, bitwise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from avplan_jax.pipeline.sensors import sensor_timeline as timeline


def _select(take, new, old):
  """`new` where `take` (N,) is true, else `old` (leaves (N, ...))."""
  return jax.tree.map(
      lambda a, b: jnp.where(
          take.reshape(take.shape + (1,) * (a.ndim - 1)), a, b
      ),
      new,
      old,
  )


def clear_unseen(
    tracks: timeline.Tracks, view: timeline.SensorView
) -> timeline.Tracks:
  """Turns slots (N,) with no valid history column into padding (all zero,
  track id -1, no valid future)."""
  seen = (tracks.valid & view.history).any(axis=-1)
  cleared = (tracks.track_id != -1) & ~seen
  empty = jax.tree.map(jnp.zeros_like, tracks).replace(
      track_id=jnp.full_like(tracks.track_id, -1)
  )
  return _select(cleared, empty, tracks)


def fill_free_slots(
    tracks: timeline.Tracks,
    candidates: timeline.Tracks,
    view: timeline.SensorView,
) -> timeline.Tracks:
  """Puts the candidates (G,) that have a valid history column into the free
  slots of `tracks` (N,), first candidate into the first free slot.

  Args:
    tracks: (N, K) slots; free ones are padding (track id -1).
    candidates: (G, K) tracks to add; those without a history observation are
      ignored.
    view: the columns (which ones are history).

  Returns:
    (N, K) slots; at most (number of free slots) candidates are added.
  """
  free = tracks.track_id == -1
  wanted = (candidates.valid & view.history).any(axis=-1)
  order = jnp.argsort(~wanted, stable=True)  # wanted candidates first
  rank = jnp.cumsum(free) - 1  # rank of each free slot among the free ones
  safe_rank = jnp.clip(rank, 0, order.shape[0] - 1)
  pick = order[safe_rank]
  take = free & (rank < wanted.sum()) & (rank < order.shape[0])
  picked = jax.tree.map(lambda leaf: leaf[pick], candidates)
  return _select(take, picked, tracks)
