"""Exact-value tests of agent removal (`pipeline.sensors.masking`)."""

import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.pipeline.sensors import masking
from tests import random_samples


def test_mask_agent_clears_only_that_slot():
  sample = random_samples.random_sample(0, num_agents=5)
  slot = int(np.flatnonzero(sample.agent_track_id >= 0)[0])
  out = masking.mask_agent(sample, slot)
  assert out.agent_track_id[slot] == -1
  assert (
      not out.agent_valid[slot].any() and not out.agent_future_valid[slot].any()
  )
  for field in (
      "agent_xy",
      "agent_yaw",
      "agent_extent",
      "agent_velocity",
      "agent_label",
      "agent_future_xy",
      "agent_future_yaw",
  ):
    assert (np.asarray(getattr(out, field))[slot] == 0).all(), field
    others = np.delete(np.asarray(getattr(out, field)), slot, axis=0)
    np.testing.assert_array_equal(
        others, np.delete(np.asarray(getattr(sample, field)), slot, axis=0)
    )
  np.testing.assert_array_equal(out.ego_future_xy, sample.ego_future_xy)


def test_mask_agent_out_of_range_slot_is_identity():
  sample = random_samples.random_sample(1, num_agents=4)
  random_samples.assert_samples_bitwise_equal(
      masking.mask_agent(sample, 4), sample
  )


def test_remove_observations_zeroes_and_clears_unseen_slots():
  sample = random_samples.random_sample(2, num_agents=3, history=2, future=3)
  sample = sample.replace(
      agent_valid=np.ones((3, 3), bool),
      agent_future_valid=np.ones((3, 3), bool),
      agent_track_id=np.int32([7, 8, 9]),
  )
  history_removed = np.array(
      [
          [True, False, False],  # slot 0 loses frame 0
          [True, True, True],  # slot 1 loses all history
          [False, False, False],
      ]
  )
  future_removed = np.array(
      [[False, False, True], [False, False, False], [False, False, False]]
  )
  out = masking.remove_observations(sample, history_removed, future_removed)
  np.testing.assert_array_equal(
      out.agent_valid,
      [[False, True, True], [False, False, False], [True, True, True]],
  )
  np.testing.assert_array_equal(
      out.agent_future_valid,
      [[True, True, False], [False, False, False], [True, True, True]],
  )
  np.testing.assert_array_equal(out.agent_track_id, [7, -1, 9])
  np.testing.assert_array_equal(out.agent_xy[0, 0], [0, 0])
  np.testing.assert_array_equal(out.agent_xy[0, 1:], sample.agent_xy[0, 1:])
  np.testing.assert_array_equal(
      out.agent_future_yaw[0], [*sample.agent_future_yaw[0, :2], 0]
  )
  assert (out.agent_extent[1] == 0).all() and (
      out.agent_future_xy[1] == 0
  ).all()
  np.testing.assert_array_equal(out.agent_xy[2], sample.agent_xy[2])


def test_jit_and_vmap_over_slots():
  sample = random_samples.random_sample(3, batch_shape=(2,), num_agents=4)
  slots = jnp.array([1, 3])
  jitted = jax.jit(masking.mask_agent)(sample, slots)
  looped = [
      masking.mask_agent(jax.tree.map(lambda x, i=i: x[i], sample), slots[i])
      for i in range(2)
  ]
  for i in range(2):
    np.testing.assert_array_equal(
        jitted.agent_track_id[i], looped[i].agent_track_id
    )
    np.testing.assert_array_equal(jitted.agent_xy[i], looped[i].agent_xy)
  # The influence analysis: every slot removed in turn.
  one = jax.tree.map(lambda x: x[0], sample)
  each = jax.jit(jax.vmap(masking.mask_agent, in_axes=(None, 0)))(
      one, jnp.arange(4)
  )
  np.testing.assert_array_equal(
      np.asarray(each.agent_track_id) == -1,
      np.eye(4, dtype=bool) | (one.agent_track_id == -1),
  )
  # Removing every observation leaves padding only.
  emptied = jax.jit(masking.remove_observations)(
      sample, sample.agent_valid, sample.agent_future_valid
  )
  assert (np.asarray(emptied.agent_track_id) == -1).all()
  assert not np.asarray(emptied.agent_future_valid).any()
  cleared = jax.jit(masking.clear_slots)(
      sample, jnp.array([True, False, False, False])
  )
  assert (np.asarray(cleared.agent_track_id[:, 0]) == -1).all()
  np.testing.assert_array_equal(cleared.agent_xy[:, 1:], sample.agent_xy[:, 1:])
