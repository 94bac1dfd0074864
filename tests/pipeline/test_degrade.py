"""Tests of perception degradation: boundaries, IoU noise, identity, per-track keys."""

import functools
import math

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from avplan_jax.data import samples
from avplan_jax.pipeline.sensors import degrade
from avplan_jax.testing import scene_factory
from tests import random_samples

AV_GRADE = degrade.DegradeParams()


def _one_frame_sample(agent_xy, ego_xy=(0.0, 0.0), ego_yaw=0.0, slots=4):
  """Unbatched sample, history of one frame, agents (n, 2) valid with yaw 0.

  Padded to `slots` agent slots (one jit compilation for all boundary tests).
  The future (one step) holds the same geometry, so both paths are exercised.
  """
  agent_xy = np.asarray(agent_xy, np.float32)
  n = agent_xy.shape[0]
  real = np.arange(slots) < n
  padded_xy = np.zeros((slots, 1, 2), np.float32)
  padded_xy[:n, 0] = agent_xy
  sample = random_samples.random_sample(
      0, num_agents=slots, history=0, future=1
  )
  return sample.replace(
      ego_history_xy=np.float32([ego_xy]),
      ego_history_yaw=np.float32([ego_yaw]),
      ego_future_xy=np.float32([ego_xy]),
      ego_future_yaw=np.float32([ego_yaw]),
      agent_xy=padded_xy,
      agent_yaw=np.zeros((slots, 1), np.float32),
      agent_valid=real[:, None],
      agent_future_xy=padded_xy,
      agent_future_yaw=np.zeros((slots, 1), np.float32),
      agent_future_valid=real[:, None],
      agent_track_id=np.where(real, np.arange(slots), -1).astype(np.int32),
  )


def _kept(agent_xy, params, **ego):
  """Whether each of the agents at `agent_xy` (n, 2) is kept (history and future)."""
  out = degrade.degrade_sample(_one_frame_sample(agent_xy, **ego), params, 0)
  np.testing.assert_array_equal(out.agent_valid, out.agent_future_valid)
  return np.asarray(out.agent_valid[: len(agent_xy), 0])


def test_range_boundary_is_exact():
  params = degrade.DegradeParams(range_m=20.0)
  # (12, 16) is exactly 20 m away; x = 20.001 is just beyond.
  kept = _kept([(12, 16), (20, 0), (20.001, 0), (-12, -16.01)], params)
  np.testing.assert_array_equal(kept, [True, True, False, False])
  # Distance is measured from the ego's position at that frame.
  kept = _kept([(9, 20), (9, 20.01)], params, ego_xy=(-3.0, 4.0))
  np.testing.assert_array_equal(kept, [True, False])


@pytest.mark.parametrize(
    "fov_deg, inside, outside",
    [
        (90.0, (1.0, 1.0), (1.0, 1.001)),  # bearing 45 deg
        (180.0, (0.0, 1.0), (-0.001, 1.0)),  # bearing 90 deg
        (270.0, (-1.0, -1.0), (-1.0, -0.999)),  # bearing -135 deg
    ],
)
def test_fov_boundary_is_exact(fov_deg, inside, outside):
  kept = _kept([inside, outside], degrade.DegradeParams(fov_deg=fov_deg))
  np.testing.assert_array_equal(kept, [True, False])


def test_fov_follows_ego_heading_and_360_sees_behind():
  facing_left = dict(ego_yaw=np.pi / 2)
  agents = [(0.0, 5.0), (5.0, 0.0), (0.0, -5.0)]  # ahead, right, behind
  kept = _kept(agents, degrade.DegradeParams(fov_deg=170.0), **facing_left)
  np.testing.assert_array_equal(kept, [True, False, False])
  kept = _kept(agents, degrade.DegradeParams(fov_deg=190.0), **facing_left)
  np.testing.assert_array_equal(kept, [True, True, False])
  kept = _kept(agents, degrade.DegradeParams(fov_deg=359.0), **facing_left)
  np.testing.assert_array_equal(kept, [True, True, False])
  kept = _kept(agents, degrade.DegradeParams(fov_deg=360.0), **facing_left)
  np.testing.assert_array_equal(kept, [True, True, True])


def test_range_is_per_frame_and_unseen_slots_become_padding():
  sample = random_samples.random_sample(4, num_agents=2, history=2, future=2)
  sample = sample.replace(
      ego_history_xy=np.zeros((3, 2), np.float32),
      ego_future_xy=np.zeros((2, 2), np.float32),
      agent_valid=np.ones((2, 3), bool),
      agent_future_valid=np.ones((2, 2), bool),
      agent_xy=np.float32(
          [[[5, 0], [15, 0], [5, 0]], [[30, 0], [40, 0], [50, 0]]]
      ),
      agent_future_xy=np.float32([[[15, 0], [5, 0]], [[5, 0], [5, 0]]]),
      agent_track_id=np.int32([3, 4]),
  )
  out = degrade.degrade_sample(sample, degrade.DegradeParams(range_m=10.0), 0)
  np.testing.assert_array_equal(
      out.agent_valid, [[True, False, True], [False, False, False]]
  )
  np.testing.assert_array_equal(
      out.agent_future_valid, [[False, True], [False, False]]
  )
  np.testing.assert_array_equal(out.agent_xy[0, 1], [0, 0])
  np.testing.assert_array_equal(out.agent_track_id, [3, -1])
  assert (out.agent_future_xy[1] == 0).all() and (
      out.agent_extent[1] == 0
  ).all()


def _box_corners(centre, yaw, length, width):
  """(4, 2) counter-clockwise corners of a rotated box."""
  half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [
      length / 2,
      width / 2,
  ]
  c, s = np.cos(yaw), np.sin(yaw)
  return half @ np.array([[c, s], [-s, c]]) + centre


def _clip(subject, edge_start, edge_end):
  """Sutherland-Hodgman: part of polygon `subject` left of the directed edge."""

  def left(p):
    d = edge_end - edge_start
    return d[0] * (p[1] - edge_start[1]) - d[1] * (p[0] - edge_start[0]) >= 0

  def crossing(p, q):
    d, e = edge_end - edge_start, q - p
    t = (d[0] * (edge_start[1] - p[1]) - d[1] * (edge_start[0] - p[0])) / (
        d[0] * e[1] - d[1] * e[0]
    )
    return p + t * e

  out = []
  for i, q in enumerate(subject):
    p = subject[i - 1]
    if left(q):
      if not left(p):
        out.append(crossing(p, q))
      out.append(q)
    elif left(p):
      out.append(crossing(p, q))
  return out


def _area(polygon):
  if len(polygon) < 3:
    return 0.0
  x, y = np.asarray(polygon).T
  return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _polygon_iou(a, b):
  inter = list(a)
  for i in range(4):
    inter = _clip(inter, b[i], b[(i + 1) % 4])
    if not inter:
      break
  i = _area(inter)
  return i / (_area(a) + _area(b) - i)


@pytest.mark.parametrize("iou", [0.1, 0.5, 0.9])
def test_shifted_box_has_target_iou(iou):
  sample = random_samples.random_sample(
      7, batch_shape=(8,), num_agents=8, history=1, future=1
  )
  params = degrade.DegradeParams(iou=iou)
  out = degrade.degrade_sample(sample, params, 3)
  ious, along = [], []
  for b, n, k in zip(*np.nonzero(sample.agent_valid)):
    length, width = (float(v) for v in sample.agent_extent[b, n])
    yaw = float(sample.agent_yaw[b, n, k])
    true_box = _box_corners(
        np.float64(sample.agent_xy[b, n, k]), yaw, length, width
    )
    noisy_box = _box_corners(
        np.float64(out.agent_xy[b, n, k]), yaw, length, width
    )
    ious.append(_polygon_iou(true_box, noisy_box))
    shift = np.float64(out.agent_xy[b, n, k]) - sample.agent_xy[b, n, k]
    along.append(
        abs(shift @ [np.cos(yaw), np.sin(yaw)])
        / (length * (1 - iou) / (1 + iou))
    )
  assert len(ious) > 60
  np.testing.assert_allclose(ious, iou, atol=1e-4)
  # The longitudinal part is uniform over [-dx_max, dx_max]: |dx| / dx_max ~ U(0, 1).
  assert max(along) <= 1 + 1e-3 and np.mean(along) == pytest.approx(
      0.5, abs=0.12
  )
  np.testing.assert_array_equal(out.agent_yaw, sample.agent_yaw)


def test_closed_form_lateral_offset_values():
  # l = 4, w = 2, u = 0.5: I = 2*4*2*0.5/1.5 = 16/3; dx = 0 -> |dy| = 2 - 4/3.
  np.testing.assert_allclose(
      degrade.lateral_offset_for_iou(0.0, 4.0, 2.0, 0.5), 2.0 / 3.0, rtol=1e-6
  )
  # dx = dx_max = 4/3 -> |dy| = 0; u = 1 -> no shift at all.
  np.testing.assert_allclose(degrade.max_longitudinal_offset(4.0, 0.5), 4 / 3)
  np.testing.assert_allclose(
      degrade.lateral_offset_for_iou(4 / 3, 4.0, 2.0, 0.5), 0.0, atol=1e-6
  )
  assert degrade.lateral_offset_for_iou(0.0, 4.0, 2.0, 1.0) == 0.0
  assert degrade.lateral_offset_for_iou(0.0, 0.0, 0.0, 0.5) == 0.0


def test_rotation_noise_is_one_offset_per_track():
  sample = random_samples.random_sample(9, batch_shape=(16,), num_agents=8)
  r = np.deg2rad(30.0)
  out = degrade.degrade_sample(
      sample, degrade.DegradeParams(rotation_noise_rad=r), 5
  )
  np.testing.assert_array_equal(out.agent_xy, sample.agent_xy)
  turn = np.angle(
      np.exp(1j * (np.asarray(out.agent_yaw, np.float64) - sample.agent_yaw))
  )
  future_turn = np.angle(
      np.exp(
          1j
          * (
              np.asarray(out.agent_future_yaw, np.float64)
              - sample.agent_future_yaw
          )
      )
  )
  offsets = []
  for b, n in zip(*np.nonzero(sample.agent_track_id >= 0)):
    per_frame = np.concatenate(
        [
            turn[b, n][sample.agent_valid[b, n]],
            future_turn[b, n][sample.agent_future_valid[b, n]],
        ]
    )
    np.testing.assert_allclose(per_frame, per_frame[0], atol=1e-5)
    offsets.append(per_frame[0])
  # ~100 draws of r * N(0, 1): sample std within 25 % of r.
  assert len(offsets) > 80
  assert np.std(offsets) == pytest.approx(r, rel=0.25)


def test_same_track_same_offset_in_every_sample_and_slot():
  scene = scene_factory.straight_road_scene(num_frames=80, num_agents=3)
  shape = samples.SampleShape(
      history_frames=2,
      future_frames=3,
      max_agents=4,
      max_lanes=1,
      max_crosswalks=1,
  )
  batch = samples.samples_at_frames(scene, jnp.array([0, 60]), shape)
  # Agents fall behind the ego, so the nearest-first slot order reverses.
  np.testing.assert_array_equal(
      batch.agent_track_id, [[100, 101, 102, -1], [102, 101, 100, -1]]
  )
  params = degrade.DegradeParams(iou=0.3, rotation_noise_rad=0.2)
  out = degrade.degrade_sample(batch, params, 11)
  shift = np.asarray(out.agent_xy[:, :, 0]) - batch.agent_xy[:, :, 0]
  turn = np.asarray(out.agent_yaw[:, :, 0]) - batch.agent_yaw[:, :, 0]
  for slot_early, slot_late in [(0, 2), (1, 1), (2, 0)]:
    np.testing.assert_allclose(
        shift[0, slot_early], shift[1, slot_late], atol=1e-5
    )
    np.testing.assert_allclose(
        turn[0, slot_early], turn[1, slot_late], atol=1e-6
    )
  assert np.abs(shift[0, 0] - shift[0, 1]).max() > 1e-2  # tracks differ
  # Another seed draws other offsets.
  other = degrade.degrade_sample(batch, params, 12)
  assert np.abs(np.asarray(other.agent_xy) - out.agent_xy).max() > 1e-2


@pytest.mark.parametrize("batch_shape", [(), (3,), (2, 2)])
def test_av_grade_is_bitwise_identity(batch_shape):
  sample = random_samples.random_sample(13, batch_shape=batch_shape)
  out = degrade.degrade_sample(sample, AV_GRADE, 0)
  random_samples.assert_samples_bitwise_equal(out, sample)
  # Also when the caller makes the params static (constants folded by XLA).
  static = jax.jit(degrade.degrade_sample, static_argnames="params")(
      sample, params=AV_GRADE, seed=0
  )
  random_samples.assert_samples_bitwise_equal(static, sample)


def test_jit_vmap_and_broadcasting_agree():
  sample = random_samples.random_sample(17, batch_shape=(3,))
  params = degrade.DegradeParams(
      range_m=40.0, fov_deg=200.0, iou=0.5, rotation_noise_rad=0.3
  )
  broadcast = degrade.degrade_sample(sample, params, 2)
  vmapped = jax.vmap(degrade.degrade_sample, in_axes=(0, None, None))(
      sample, params, 2
  )
  jax.tree.map(
      functools.partial(np.testing.assert_allclose, atol=1e-6),
      vmapped,
      broadcast,
  )
  # Traced params (e.g. vmapped over a sweep) give the same answer as static ones.
  swept = jax.vmap(degrade.degrade_sample, in_axes=(None, 0, None))(
      sample, jax.tree.map(lambda v: jnp.array([v, v]), params), 2
  )
  np.testing.assert_allclose(swept.agent_xy[1], broadcast.agent_xy, atol=1e-6)


def test_from_config_validates_with_field_names():
  config = ml_collections.ConfigDict(
      dict(
          range_m=math.inf,
          fov_deg=360.0,
          iou=1.0,
          rotation_noise_deg=30.0,
          seed=0,
      )
  )
  params = degrade.DegradeParams.from_config(config)
  assert params.rotation_noise_rad == pytest.approx(math.pi / 6)
  for field, bad in [
      ("iou", 0.0),
      ("fov_deg", 400.0),
      ("range_m", -1.0),
      ("rotation_noise_deg", float("nan")),
  ]:
    broken = ml_collections.ConfigDict(config.to_dict())
    broken[field] = bad
    with pytest.raises(ValueError, match=rf"config\.degrade\.{field} must be"):
      degrade.DegradeParams.from_config(broken)
  with pytest.raises(
      ValueError, match=r"DegradeParams\.iou must be in \(0, 1\]"
  ):
    degrade.DegradeParams(iou=1.5).validated()


def test_helpers_can_be_jitted():
  points = jnp.float32([[[3.0, 4.0], [30.0, 0.0]], [[-5.0, 0.0], [0.0, 2.0]]])
  ego_xy, ego_yaw = jnp.zeros((2, 2)), jnp.zeros((2,))
  np.testing.assert_array_equal(
      jax.jit(degrade.visible)(points, ego_xy, ego_yaw, 10.0, 180.0),
      [[True, False], [False, True]],
  )
  keys = jax.jit(degrade.track_keys)(
      1, jnp.int32([4, 4]), jnp.int32([[7, 8], [8, 7]])
  )
  offset, turn = jax.jit(degrade.track_noise)(
      keys,
      jnp.full((2, 2, 2), 3.0),
      degrade.DegradeParams(iou=0.5, rotation_noise_rad=0.1),
  )
  np.testing.assert_array_equal(
      offset[0, 0], offset[1, 1]
  )  # same track, same draw
  np.testing.assert_array_equal(turn[0, 1], turn[1, 0])
  dy = jax.jit(degrade.lateral_offset_for_iou)(0.0, 4.0, 2.0, 0.5)
  np.testing.assert_allclose(dy, 2.0 / 3.0, rtol=1e-6)
  np.testing.assert_allclose(
      jax.jit(degrade.max_longitudinal_offset)(4.0, 0.5), 4.0 / 3.0, rtol=1e-6
  )
