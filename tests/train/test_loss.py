"""Exact-value tests of the imitation loss and the displacement metrics."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.evaluation import open_loop
from avplan_jax.train import loss
from configs import base

# Two samples, T = 3. Sample 0: errors 3-4-5 at step 0, exact at step 1, a yaw
# error across the +-pi seam at step 2. Sample 1: only step 0 valid, 2 m off;
# its invalid steps predict nonsense that must be ignored.
PREDICTED = jnp.array(
    [
        [[3.0, 4.0, 0.0], [1.0, 1.0, 0.5], [2.0, 0.0, 3.1]],
        [[0.0, 2.0, 0.0], [100.0, 0.0, 3.0], [-50.0, 7.0, 1.0]],
    ]
)
TARGET = loss.TrajectoryTarget(
    xy=jnp.array(
        [
            [[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]],
            [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
        ]
    ),
    yaw=jnp.array([[0.0, 0.5, -3.1], [0.0, 0.0, 0.0]]),
    valid=jnp.array([[True, True, True], [True, False, False]]),
)
SEAM_ERROR = 2 * math.pi - 6.2  # |wrap(3.1 - (-3.1))|


def test_displacement_per_step_masks_invalid_steps():
  np.testing.assert_allclose(
      loss.displacement_per_step(PREDICTED[..., :2], TARGET),
      [[5.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
      atol=1e-6,
  )


def test_yaw_error_wraps_across_pi():
  np.testing.assert_allclose(
      loss.yaw_error_per_step(PREDICTED[..., 2], TARGET),
      [[0.0, 0.0, SEAM_ERROR], [0.0, 0.0, 0.0]],
      atol=1e-6,
  )


def test_per_sample_and_batch_loss():
  per_sample = loss.per_sample_loss(PREDICTED, TARGET, yaw_weight=2.0)
  np.testing.assert_allclose(
      per_sample, [5.0 + 2.0 * SEAM_ERROR, 2.0], rtol=1e-6
  )
  np.testing.assert_allclose(
      loss.trajectory_loss(PREDICTED, TARGET, yaw_weight=2.0),
      (7.0 + 2.0 * SEAM_ERROR) / 2,
      rtol=1e-6,
  )


def test_the_default_loss_is_the_studys_position_loss():
  # Eq. (1): the sum over steps of the L2 position error; the yaw error of
  # sample 0 (across the seam) does not count.
  yaw_weight = base.get_config().train.yaw_weight
  np.testing.assert_allclose(
      loss.per_sample_loss(PREDICTED, TARGET, yaw_weight), [5.0, 2.0], rtol=1e-6
  )
  np.testing.assert_allclose(
      loss.trajectory_loss(PREDICTED, TARGET, yaw_weight), 3.5, rtol=1e-6
  )


def test_ade_and_fde_average_over_valid_entries():
  # ADE: (5 + 0 + 0 + 2) / 4 valid steps. FDE: each sample's last valid step,
  # sample 0 at step 2 (error 0), sample 1 at step 0 (error 2). Per step: step 0
  # (5 + 2) / 2, steps 1-2 sample 0.
  np.testing.assert_allclose(
      loss.average_displacement(PREDICTED, TARGET), 1.75, rtol=1e-6
  )
  np.testing.assert_allclose(
      loss.final_displacement(PREDICTED, TARGET), 1.0, atol=1e-6
  )
  np.testing.assert_allclose(
      loss.mean_displacement_per_step(PREDICTED, TARGET),
      [3.5, 0.0, 0.0],
      atol=1e-6,
  )


def test_training_and_evaluation_report_the_same_fde():
  # Open-loop evaluation's FDE (per-sample last valid step) is the training one.
  rng = np.random.default_rng(0)
  predicted = jnp.float32(rng.normal(0, 3, (8, 5, 3)))
  valid = jnp.arange(5)[None] < jnp.array([5, 5, 4, 1, 3, 0, 5, 2])[:, None]
  target = loss.TrajectoryTarget(
      xy=jnp.float32(rng.normal(0, 3, (8, 5, 2))),
      yaw=jnp.zeros((8, 5)),
      valid=valid,
  )
  totals = jax.device_get(open_loop.batch_totals(predicted, target.xy, valid))
  evaluated = open_loop.open_loop_metrics(totals)["fde"]
  np.testing.assert_allclose(
      loss.final_displacement(predicted, target), evaluated, rtol=1e-6
  )


def test_last_valid_index():
  valid = jnp.array([[1, 1, 0, 0], [1, 1, 1, 1], [0, 0, 0, 0]], bool)
  np.testing.assert_array_equal(loss.last_valid_index(valid), [1, 3, 0])


def test_metrics_are_zero_not_nan_without_valid_steps():
  empty = TARGET.replace(valid=jnp.zeros_like(TARGET.valid))
  assert float(loss.average_displacement(PREDICTED, empty)) == 0.0
  assert float(loss.final_displacement(PREDICTED, empty)) == 0.0


@pytest.mark.parametrize("batch_shape", [(), (4,), (2, 3)])
def test_any_leading_batch_dims(batch_shape):
  predicted = jnp.broadcast_to(PREDICTED[0], batch_shape + (3, 3))
  target = jax.tree.map(
      lambda x: jnp.broadcast_to(x[0], batch_shape + x.shape[1:]), TARGET
  )
  per_sample = loss.per_sample_loss(predicted, target, yaw_weight=1.0)
  assert per_sample.shape == batch_shape
  np.testing.assert_allclose(per_sample, 5.0 + SEAM_ERROR, rtol=1e-6)


def test_gradient_is_finite_where_prediction_equals_target():
  exact = jnp.concatenate([TARGET.xy, TARGET.yaw[..., None]], axis=-1)
  grads = jax.grad(loss.trajectory_loss)(exact, TARGET, 1.0)
  assert np.all(np.isfinite(grads))
  # Away from 0 the position gradient is the unit error direction / batch:
  # step 0 of sample 0 errs by (3, 4), so d loss / d p = (0.6, 0.8) / 2.
  grads = jax.grad(loss.trajectory_loss)(PREDICTED, TARGET, 1.0)
  np.testing.assert_allclose(grads[0, 0, :2], [0.3, 0.4], rtol=1e-6)
  np.testing.assert_array_equal(grads[1, 1:], 0.0)  # invalid steps


def test_loss_functions_can_be_jitted():
  jitted = jax.jit(loss.trajectory_loss)
  np.testing.assert_allclose(
      jitted(PREDICTED, TARGET, 2.0), (7.0 + 2.0 * SEAM_ERROR) / 2, rtol=1e-6
  )
  np.testing.assert_allclose(
      jax.jit(loss.average_displacement)(PREDICTED, TARGET), 1.75, rtol=1e-6
  )
  np.testing.assert_allclose(
      jax.jit(loss.mean_displacement_per_step)(PREDICTED, TARGET),
      [3.5, 0.0, 0.0],
      atol=1e-6,
  )
  np.testing.assert_allclose(
      jax.jit(loss.safe_norm)(jnp.array([3.0, 4.0])), 5.0
  )
