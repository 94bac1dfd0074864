"""Random `Sample`s that honour the padding contract, for identity and bound tests."""

import jax
import numpy as np

from avplan_jax.data import structs


def random_sample(
    seed,
    batch_shape=(),
    num_agents=6,
    history=3,
    future=5,
    lanes=3,
    lane_points=4,
    crosswalks=2,
    crosswalk_points=4,
):
  """A `Sample` of random values with batch dims `batch_shape` (numpy arrays).

  Masks are random; every value under a false mask is zero, and a slot with no
  valid history frame is padding (track id -1), as `build_sample` guarantees.
  """
  rng = np.random.default_rng(seed)
  b = tuple(batch_shape)
  n, h, t = num_agents, history + 1, future

  def uniform(shape, low, high):
    return rng.uniform(low, high, b + shape).astype(np.float32)

  def masked(values, mask):
    mask = mask.reshape(mask.shape + (1,) * (values.ndim - mask.ndim))
    return np.where(mask, values, 0).astype(values.dtype)

  agent_valid = rng.random(b + (n, h)) < 0.7
  seen = agent_valid.any(-1)
  agent_future_valid = (rng.random(b + (n, t)) < 0.7) & seen[..., None]
  ego_history_valid = np.ones(b + (h,), bool)
  ego_future_valid = np.ones(b + (t,), bool)
  track_id = np.stack(
      [rng.permutation(1000)[:n] for _ in range(int(np.prod(b, dtype=int)))]
  )
  track_id = np.where(seen, track_id.reshape(b + (n,)), -1).astype(np.int32)
  lane_valid = rng.random(b + (lanes, lane_points)) < 0.8
  crosswalk_valid = rng.random(b + (crosswalks, crosswalk_points)) < 0.8
  return structs.Sample(
      scene_index=rng.integers(0, 50, b).astype(np.int32),
      frame_index=rng.integers(0, 200, b).astype(np.int32),
      ego_pose=np.concatenate(
          [uniform((2,), -500, 500), uniform((1,), -np.pi, np.pi)], -1
      ),
      ego_extent=np.broadcast_to(
          np.float32([structs.EGO_LENGTH_M, structs.EGO_WIDTH_M]), b + (2,)
      ).copy(),
      ego_history_xy=uniform((h, 2), -10, 10),
      ego_history_yaw=uniform((h,), -0.5, 0.5),
      ego_history_valid=ego_history_valid,
      ego_future_xy=uniform((t, 2), -10, 10),
      ego_future_yaw=uniform((t,), -0.5, 0.5),
      ego_future_valid=ego_future_valid,
      agent_xy=masked(uniform((n, h, 2), -60, 60), agent_valid),
      agent_yaw=masked(uniform((n, h), -np.pi, np.pi), agent_valid),
      agent_extent=masked(
          np.stack([uniform((n,), 1, 6), uniform((n,), 0.5, 2.5)], -1), seen
      ),
      agent_velocity=masked(uniform((n, 2), -10, 10), seen),
      agent_label=masked(rng.integers(3, 16, b + (n,)).astype(np.int32), seen),
      agent_track_id=track_id,
      agent_valid=agent_valid,
      agent_future_xy=masked(uniform((n, t, 2), -60, 60), agent_future_valid),
      agent_future_yaw=masked(
          uniform((n, t), -np.pi, np.pi), agent_future_valid
      ),
      agent_future_valid=agent_future_valid,
      map=structs.MapPolylines(
          lane_left=masked(
              uniform((lanes, lane_points, 2), -50, 50), lane_valid
          ),
          lane_right=masked(
              uniform((lanes, lane_points, 2), -50, 50), lane_valid
          ),
          lane_valid=lane_valid,
          lane_state=rng.integers(0, 5, b + (lanes,)).astype(np.int32),
          crosswalk=masked(
              uniform((crosswalks, crosswalk_points, 2), -50, 50),
              crosswalk_valid,
          ),
          crosswalk_valid=crosswalk_valid,
      ),
  )


def assert_samples_bitwise_equal(actual, expected):
  """Every leaf equal in dtype, shape and bits (so -0.0 != 0.0 and NaN == NaN)."""
  actual_leaves = jax.tree.leaves_with_path(actual)
  expected_leaves = jax.tree.leaves(expected)
  assert len(actual_leaves) == len(expected_leaves)
  for (path, a), e in zip(actual_leaves, expected_leaves):
    a, e = np.atleast_1d(np.asarray(a)), np.atleast_1d(np.asarray(e))
    name = jax.tree_util.keystr(path)
    assert a.dtype == e.dtype and a.shape == e.shape, name
    np.testing.assert_array_equal(
        a.view(np.uint8), e.view(np.uint8), err_msg=name
    )
