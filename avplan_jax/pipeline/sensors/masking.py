"""Removing agent observations from a `Sample` while keeping its padding contract.

Two consumers remove agents: perception degradation drops the observations a cheaper
sensor would miss (frame by frame), and the influence analysis drops one agent slot
entirely. Both must return a sample that `samples.build_sample` could have produced:

* a removed observation is invalid and its values are zero;
* a slot is defined by being seen somewhere in the history window, so a slot that
  has no history observation left becomes padding: track id -1, every field zero,
  no valid future.

Removal is written as `jnp.where(removed, 0, value)`, so when nothing is removed
every leaf is returned bitwise unchanged (the AV-grade identity relies on it).
All functions are pure jnp and accept any leading batch dimensions `...`.
"""

from __future__ import annotations

import jax.numpy as jnp

from avplan_jax.data import structs


def _zero_where(values, removed):
  """Zeros `values` (..., *) where `removed` (...) is true; other entries untouched."""
  removed = removed.reshape(removed.shape + (1,) * (values.ndim - removed.ndim))
  return jnp.where(removed, jnp.zeros_like(values), values)


def clear_slots(sample: structs.Sample, cleared) -> structs.Sample:
  """Turns the agent slots where `cleared` (..., N) is true into padding.

  Args:
    sample: `Sample` with N agent slots.
    cleared: (..., N) bool, broadcastable against the sample's batch dimensions.

  Returns:
    The sample with those slots invalid everywhere, zero in every agent field and
    track id -1; other slots are bitwise unchanged.
  """
  cleared = jnp.broadcast_to(cleared, sample.agent_track_id.shape)
  return sample.replace(
      agent_xy=_zero_where(sample.agent_xy, cleared),
      agent_yaw=_zero_where(sample.agent_yaw, cleared),
      agent_extent=_zero_where(sample.agent_extent, cleared),
      agent_velocity=_zero_where(sample.agent_velocity, cleared),
      agent_label=_zero_where(sample.agent_label, cleared),
      agent_track_id=jnp.where(cleared, -1, sample.agent_track_id),
      agent_valid=sample.agent_valid & ~cleared[..., None],
      agent_future_xy=_zero_where(sample.agent_future_xy, cleared),
      agent_future_yaw=_zero_where(sample.agent_future_yaw, cleared),
      agent_future_valid=sample.agent_future_valid & ~cleared[..., None],
  )


def remove_observations(
    sample: structs.Sample, history_removed, future_removed
) -> structs.Sample:
  """Removes individual agent observations; slots left unseen become padding.

  Args:
    sample: `Sample` with N slots, H+1 history and T future frames.
    history_removed: (..., N, H+1) bool, observations to drop from the history.
    future_removed: (..., N, T) bool, observations to drop from the future.

  Returns:
    The sample with the removed observations invalid and zero. A slot that was seen
    in the history before and has no history observation left is cleared entirely
    (`clear_slots`), future included, as `build_sample` would never have picked it.
  """
  agent_valid = sample.agent_valid & ~history_removed
  unseen_now = sample.agent_exists & ~agent_valid.any(axis=-1)
  thinned = sample.replace(
      agent_xy=_zero_where(sample.agent_xy, history_removed),
      agent_yaw=_zero_where(sample.agent_yaw, history_removed),
      agent_valid=agent_valid,
      agent_future_xy=_zero_where(sample.agent_future_xy, future_removed),
      agent_future_yaw=_zero_where(sample.agent_future_yaw, future_removed),
      agent_future_valid=sample.agent_future_valid & ~future_removed,
  )
  return clear_slots(thinned, unseen_now)


def mask_agent(sample: structs.Sample, agent_slot) -> structs.Sample:
  """Removes one agent slot entirely (the influence analysis' counterfactual).

  Args:
    sample: `Sample` with N slots.
    agent_slot: (...) int slot index per sample (may be traced; an index outside
      [0, N) removes nothing). Vmap over it to remove each slot in turn.

  Returns:
    The sample with that slot turned into padding; everything else bitwise
    unchanged.
  """
  num_slots = sample.agent_track_id.shape[-1]
  slot = jnp.asarray(agent_slot)[..., None]
  return clear_slots(sample, jnp.arange(num_slots) == slot)
