"""Exact-value tests of the sample builder on a hand-made scene."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.data import samples
from avplan_jax.testing import scene_factory

SHAPE = samples.SampleShape(
    history_frames=3,
    future_frames=12,
    max_agents=4,
    max_lanes=2,
    max_crosswalks=1,
)


def test_ego_history_and_future_in_ego_frame():
  scene = scene_factory.straight_road_scene(num_frames=40, speed=10.0)
  s = samples.samples_at_frames(scene, jnp.array([5]), SHAPE)
  # 10 m/s at 10 Hz: 1 m per frame, ego frame centred at x = 5.
  np.testing.assert_allclose(
      s.ego_history_xy[0, :, 0], [0, -1, -2, -3], atol=1e-5
  )
  np.testing.assert_allclose(
      s.ego_future_xy[0, :, 0], np.arange(1, 13), atol=1e-5
  )
  assert s.ego_future_valid.all() and s.ego_history_valid.all()


def test_scene_ends_are_masked_not_clamped():
  scene = scene_factory.straight_road_scene(num_frames=40, padded_frames=48)
  s = samples.samples_at_frames(scene, jnp.array([1, 35]), SHAPE)
  np.testing.assert_array_equal(
      s.ego_history_valid[0], [True, True, False, False]
  )
  np.testing.assert_array_equal(s.ego_future_valid[1], np.arange(12) < 4)
  assert (s.ego_future_xy[1, 4:] == 0).all()
  assert (s.agent_future_valid[1][:, 4:] == False).all()  # noqa: E712


def test_agents_sorted_nearest_first_with_padding():
  scene = scene_factory.straight_road_scene(num_agents=3)
  s = samples.samples_at_frames(scene, jnp.array([0]), SHAPE)
  np.testing.assert_array_equal(s.agent_track_id[0], [100, 101, 102, -1])
  np.testing.assert_allclose(
      s.agent_xy[0, :3, 0, :], [[10, 3.5], [20, 3.5], [30, 3.5]]
  )
  assert not s.agent_valid[0, 3].any() and (s.agent_xy[0, 3] == 0).all()
  # Frame 0 has no history: only index 0 valid.
  np.testing.assert_array_equal(
      s.agent_valid[0, 0], [True, False, False, False]
  )


def test_simulated_pose_rotates_everything():
  scene = scene_factory.straight_road_scene()
  pose = jnp.array([0.0, 0.0, np.pi / 2])
  s = samples.build_sample(scene, 0, pose, SHAPE)
  # An agent at (10, 3.5) seen from a pose facing +y lies at (3.5, -10).
  np.testing.assert_allclose(s.agent_xy[0, 0], [3.5, -10.0], atol=1e-5)
  np.testing.assert_allclose(s.agent_yaw[0, 0], -np.pi / 2, atol=1e-6)


def test_map_selected_and_masked():
  scene = scene_factory.straight_road_scene()
  s = samples.samples_at_frames(scene, jnp.array([0]), SHAPE)
  assert s.map.lane_valid[0, 0].all() and not s.map.lane_valid[0, 1].any()
  assert s.map.lane_state[0, 0] == 2 and s.map.lane_state[0, 1] == 0
  np.testing.assert_allclose(
      s.map.crosswalk[0, 0, :4], [[60, -4], [64, -4], [64, 4], [60, 4]]
  )


@pytest.mark.parametrize("frames", [[0], [3, 7, 11]])
def test_jit_vmap_shapes(frames):
  scene = scene_factory.straight_road_scene()
  s = samples.samples_at_frames(scene, jnp.array(frames), SHAPE)
  assert s.agent_xy.shape == (len(frames), 4, 4, 2)
  assert s.map.lane_left.shape == (len(frames), 2, 16, 2)
  batched = jax.tree.map(lambda *x: np.stack(x), scene, scene)
  out = jax.vmap(
      lambda sc: samples.samples_at_frames(sc, jnp.array(frames), SHAPE)
  )(batched)
  assert out.agent_xy.shape == (2, len(frames), 4, 4, 2)
