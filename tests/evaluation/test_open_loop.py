"""Exact-value tests of ADE / FDE / per-step errors and their accumulation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.data import samples as samples_lib
from avplan_jax.evaluation import open_loop
from avplan_jax.evaluation import policies
from avplan_jax.testing import scene_factory

SHAPE = samples_lib.SampleShape(
    history_frames=2,
    future_frames=12,
    max_agents=3,
    max_lanes=2,
    max_crosswalks=1,
)


def _scene_batches(frame_batches, valid=None):
  """(samples, sample_valid) pairs of the straight road at the given frames."""
  scene = scene_factory.straight_road_scene(num_frames=40, speed=10.0)
  valid = valid or [np.ones(len(f), bool) for f in frame_batches]
  return [
      (samples_lib.samples_at_frames(scene, jnp.array(f), SHAPE), np.array(v))
      for f, v in zip(frame_batches, valid)
  ]


def test_expert_replay_has_zero_error():
  metrics = open_loop.evaluate_open_loop(
      policies.expert_replay_policy, _scene_batches([[0, 5, 38], [39]])
  )
  assert metrics["ade"] == 0.0 and metrics["fde"] == 0.0
  # Frame 39 is the last one: no valid future, so it is not a sample.
  assert metrics["num_samples"] == 3
  assert metrics["step_error"] == [0.0] * 12
  assert metrics["step_count"] == [3] + [2] * 11


def test_constant_velocity_errors_masked_at_scene_end_and_padding():
  # Expert: 1 m per frame. Policy: 0.7 m per frame, error 0.3 * (t + 1).
  # Frame 35 of 40 has 4 valid steps: ADE 0.3 * 2.5, FDE 0.3 * 4. The second
  # batch's repeat of frame 0 is padding (invalid) and must not count.
  metrics = open_loop.evaluate_open_loop(
      policies.constant_velocity_policy(7.0),
      _scene_batches([[0, 5], [35, 0]], valid=[[True, True], [True, False]]),
  )
  np.testing.assert_allclose(
      metrics["ade"], (2 * 0.3 * 6.5 + 0.3 * 2.5) / 3, atol=1e-5
  )
  np.testing.assert_allclose(
      metrics["fde"], (2 * 0.3 * 12 + 0.3 * 4) / 3, atol=1e-5
  )
  np.testing.assert_allclose(
      metrics["step_error"], 0.3 * np.arange(1, 13), atol=1e-5
  )
  assert metrics["step_count"] == [3] * 4 + [2] * 8
  # Pooled over the 28 valid points: (2 * 0.3 * 78 + 0.3 * 10) / 28.
  np.testing.assert_allclose(
      metrics["ade_pooled"], (2 * 0.3 * 78 + 0.3 * 10) / 28, atol=1e-5
  )


def _totals(errors_x, valid):
  """Totals of predictions offset along x by `errors_x` (B, T) from zero targets."""
  errors_x = jnp.asarray(errors_x, jnp.float32)
  predicted = jnp.stack([errors_x, jnp.zeros_like(errors_x)], -1)
  return open_loop.batch_totals(
      predicted, jnp.zeros_like(predicted), jnp.asarray(valid)
  )


def test_offset_error_is_euclidean():
  predicted = jnp.broadcast_to(jnp.array([3.0, 4.0, 0.5]), (2, 12, 3))
  totals = open_loop.batch_totals(
      predicted, jnp.zeros((2, 12, 2)), jnp.ones((2, 12), bool)
  )
  metrics = open_loop.open_loop_metrics(jax.device_get(totals))
  np.testing.assert_allclose([metrics["ade"], metrics["fde"]], [5.0, 5.0])


def test_fde_reads_last_valid_step():
  errors = np.arange(1, 7, dtype=np.float32)[None]  # 1..6
  valid = (np.arange(6) < 4)[None]
  metrics = open_loop.open_loop_metrics(jax.device_get(_totals(errors, valid)))
  assert metrics["ade"] == 2.5 and metrics["fde"] == 4.0
  assert metrics["ade_pooled"] == 2.5
  assert metrics["step_count"] == [1, 1, 1, 1, 0, 0]
  assert np.isnan(metrics["step_error"][4])


def test_accumulation_is_exact_not_a_mean_of_batch_means():
  # Batch 1: two samples with error 1. Batch 2: one sample with error 4.
  # ADE over samples = 6 / 3 = 2 (the mean of batch means would be 2.5).
  first = _totals(np.ones((2, 3)), np.ones((2, 3), bool))
  second = _totals(np.full((1, 3), 4.0), np.ones((1, 3), bool))
  total = open_loop.add_totals(open_loop.zero_totals(3), jax.device_get(first))
  total = open_loop.add_totals(total, jax.device_get(second))
  metrics = open_loop.open_loop_metrics(total)
  assert metrics["ade"] == 2.0 and metrics["fde"] == 2.0
  assert metrics["num_samples"] == 3


def test_empty_evaluation_is_nan_and_no_batches_raises():
  metrics = open_loop.open_loop_metrics(open_loop.zero_totals(4))
  assert np.isnan(metrics["ade"]) and metrics["num_samples"] == 0
  with pytest.raises(ValueError, match="no batch"):
    open_loop.evaluate_open_loop(policies.stand_still_policy, [])


def test_jit():
  valid = jnp.ones((2, 5), bool)
  totals = jax.jit(open_loop.batch_totals)(
      jnp.ones((2, 5, 3)), jnp.zeros((2, 5, 2)), valid
  )
  np.testing.assert_allclose(
      totals.step_error_sum, np.full(5, 2 * np.sqrt(2)), rtol=1e-6
  )
  errors = jax.jit(open_loop.displacement_errors)(
      jnp.ones((3, 5, 2)), jnp.zeros((3, 5, 2))
  )
  assert errors.shape == (3, 5)


def test_per_scene_sums_add_up_to_the_totals():
  # Frames 0 and 5 are labelled scene 7, frame 35 scene 2; the padding repeat of
  # frame 0 (scene 7) must not count. Errors as in the constant-velocity test.
  batches = _scene_batches(
      [[0, 5], [35, 0]], valid=[[True, True], [True, False]]
  )
  labels = [[7, 7], [2, 7]]
  batches = [
      (samples.replace(scene_index=jnp.array(l, jnp.int32)), valid)
      for (samples, valid), l in zip(batches, labels)
  ]
  metrics = open_loop.evaluate_open_loop(
      policies.constant_velocity_policy(7.0), batches
  )
  per_scene = metrics["per_scene"]
  assert per_scene["scene_index"] == [2, 7]
  assert per_scene["num_samples"] == [1, 2]
  np.testing.assert_allclose(
      per_scene["ade_sum"], [0.3 * 2.5, 2 * 0.3 * 6.5], atol=1e-5
  )
  np.testing.assert_allclose(
      per_scene["fde_sum"], [0.3 * 4, 2 * 0.3 * 12], atol=1e-5
  )
  np.testing.assert_allclose(
      sum(per_scene["ade_sum"]) / 3, metrics["ade"], atol=1e-6
  )
