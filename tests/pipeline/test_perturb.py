"""Tests of the Ackermann ego perturbation (`pipeline.perturb.perturb`)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax import geometry
from avplan_jax.data import samples
from avplan_jax.evaluation import closed_loop
from avplan_jax.pipeline.perturb import ackermann
from avplan_jax.pipeline.perturb import perturb
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.testing import scene_factory
from configs import base
from tests import random_samples
from tests.trajectory_checks import assert_feasible

DT = 0.1
T = 12
BATCH = 64
ALWAYS = perturb.PerturbParams(probability=1.0)  # the study's stds, 2-std clip
SHAPE = samples.SampleShape(
    history_frames=3,
    future_frames=T,
    max_agents=4,
    max_lanes=2,
    max_crosswalks=1,
)


def _arc(distance, curvature):
  """(..., 2) points and (...) headings at `distance` along a circle from the origin."""
  chord = distance * np.sinc(curvature * distance / (2 * np.pi))
  turn = curvature * distance
  return (
      np.stack([chord * np.cos(turn / 2), chord * np.sin(turn / 2)], -1),
      turn,
  )


def arc_samples(speeds, curvatures, seed=0):
  """Batch of samples whose expert drives a circle at constant speed (history too).

  Agents and map are random (`random_samples`), so re-framing is exercised.
  """
  speeds = np.asarray(speeds, np.float64)[:, None]
  curvatures = np.asarray(curvatures, np.float64)[:, None]
  # Sizes of SHAPE on the straight-road scene: one jit compilation for both.
  batch = random_samples.random_sample(
      seed,
      (len(speeds),),
      num_agents=SHAPE.max_agents,
      history=SHAPE.history_frames,
      future=T,
      lanes=SHAPE.max_lanes,
      lane_points=16,
      crosswalks=SHAPE.max_crosswalks,
      crosswalk_points=8,
  )
  hist_xy, hist_yaw = _arc(-speeds * DT * np.arange(4), curvatures)
  fut_xy, fut_yaw = _arc(speeds * DT * np.arange(1, T + 1), curvatures)
  return batch.replace(
      ego_history_xy=hist_xy.astype(np.float32),
      ego_history_yaw=hist_yaw.astype(np.float32),
      ego_future_xy=fut_xy.astype(np.float32),
      ego_future_yaw=fut_yaw.astype(np.float32),
  )


def _offsets(out, original):
  """(..., 3) perturbation offsets recovered from the ego poses."""
  return np.asarray(geometry.relative_pose(out.ego_pose, original.ego_pose))


def _expert_in_new_frame(original, offset):
  """Expert future (..., T, 2), (..., T) expressed in the perturbed frame."""
  xy = geometry.to_frame(original.ego_future_xy, offset[..., None, :])
  yaw = geometry.wrap_angle(original.ego_future_yaw - offset[..., None, 2])
  return np.asarray(xy), np.asarray(yaw)


def _poses(sample):
  return np.concatenate(
      [sample.ego_future_xy, sample.ego_future_yaw[..., None]], -1
  )


def _straight_road_batch():
  """(scene, frames (BATCH,), samples) on the straight road, 0 to 1.5 s in.

  Early frames keep the three agents >= 5 m apart in distance from any pose
  within the clip, so the nearest-first slot order survives the perturbation.
  """
  scene = scene_factory.straight_road_scene()
  frames = jnp.arange(BATCH) % 16
  return scene, frames, samples.samples_at_frames(scene, frames, SHAPE)


@pytest.mark.parametrize("solver", sorted(perturb.SOLVERS))
def test_probability_zero_is_bitwise_identity(solver):
  never = ALWAYS._replace(probability=0.0)
  batch = arc_samples(np.linspace(0, 15, BATCH), np.linspace(-0.2, 0.2, BATCH))
  random_samples.assert_samples_bitwise_equal(
      perturb.perturb_sample(batch, never, jax.random.key(0), solver=solver),
      batch,
  )
  _, _, road = _straight_road_batch()
  random_samples.assert_samples_bitwise_equal(
      perturb.perturb_sample(road, never, jax.random.key(1), solver=solver),
      road,
  )


def test_perturbed_sample_is_the_sample_seen_from_the_perturbed_pose():
  scene, frames, road = _straight_road_batch()
  out = perturb.perturb_sample(road, ALWAYS, jax.random.key(3))
  offset = _offsets(out, road)
  assert (np.abs(offset[:, 0]) > 1e-3).all()  # every sample perturbed
  assert np.abs(offset).max(axis=0).min() > 0.5  # in all three components
  clip = np.array([3.0, 1.0, math.pi / 3])  # 2 std
  assert (np.abs(offset) < clip + 1e-5).all()
  seen_from = jax.jit(
      jax.vmap(samples.build_sample, in_axes=(None, 0, 0, None)),
      static_argnums=3,
  )
  expected = seen_from(
      jax.tree.map(jnp.asarray, scene), frames, out.ego_pose, SHAPE
  )
  for field in (
      "agent_xy",
      "agent_yaw",
      "agent_velocity",
      "agent_future_xy",
      "agent_future_yaw",
      "agent_track_id",
      "agent_valid",
      "ego_history_valid",
      "ego_future_valid",
  ):
    np.testing.assert_allclose(
        getattr(out, field), getattr(expected, field), atol=1e-4, err_msg=field
    )
  for field in ("lane_left", "lane_right", "crosswalk", "lane_valid"):
    np.testing.assert_allclose(
        getattr(out.map, field),
        getattr(expected.map, field),
        atol=1e-4,
        err_msg=field,
    )


@jax.jit
def _closed_loop_samples(scene, frames, poses):
  """The samples `closed_loop.rollout_step` gives its policy for scenes (B,) of
  `scene` at `frames` (B,) and simulated `poses` (B, 3), where the ego has
  driven the logged path carried rigidly by the perturbation (each logged pose
  of frames <= f expressed relative to the logged pose at f, then placed
  relative to the simulated pose)."""
  batch = frames.shape[0]
  scenes = jax.tree.map(
      lambda x: jnp.broadcast_to(x, (batch,) + x.shape), scene
  )
  logged = jnp.concatenate([scene.ego_xy, scene.ego_yaw[:, None]], -1)  # (F, 3)

  def driven_state(frame, pose):
    state = closed_loop.initial_state(scene, 0)
    carried = geometry.compose(
        pose, geometry.relative_pose(logged, logged[frame])
    )  # (F, 3)
    past = (jnp.arange(logged.shape[0]) <= frame)[:, None]
    path = jnp.where(past, carried, logged)
    return state.replace(
        pose=pose, frame=frame, driven_xy=path[:, :2], driven_yaw=path[:, 2]
    )

  state = jax.vmap(driven_state)(frames.astype(jnp.int32), poses)
  seen = []

  def recording_policy(batched):
    seen.append(batched)
    return jnp.zeros((batch, T, 3))

  params = closed_loop.ClosedLoopParams(
      sample_shape=SHAPE, start_frame=0, max_steps=1, max_deviation_m=4.0
  )
  closed_loop.rollout_step(recording_policy, scenes, state, params)
  return seen[0]


def test_perturbed_ego_is_what_the_closed_loop_planner_sees_at_that_pose():
  # Current ego at the origin with heading 0 (box at the raster centre), history
  # carried with it: the ego channels equal those of the closed-loop sample at
  # the same pose, bit for bit.
  scene, frames, road = _straight_road_batch()
  out = perturb.perturb_sample(road, ALWAYS, jax.random.key(3))
  assert np.abs(_offsets(out, road)).max(axis=0).min() > 0.5
  np.testing.assert_array_equal(out.ego_history_xy[:, 0], 0.0)
  np.testing.assert_array_equal(out.ego_history_yaw[:, 0], 0.0)
  driving = _closed_loop_samples(
      jax.tree.map(jnp.asarray, scene), frames, out.ego_pose
  )
  np.testing.assert_allclose(driving.ego_pose, out.ego_pose, atol=1e-6)
  np.testing.assert_array_equal(
      driving.ego_history_valid, out.ego_history_valid
  )
  np.testing.assert_allclose(
      driving.ego_history_xy, out.ego_history_xy, atol=1e-4
  )
  np.testing.assert_allclose(
      driving.ego_history_yaw, out.ego_history_yaw, atol=1e-5
  )
  config = base.get_config().raster
  with config.unlocked():
    config.size, config.pixel_size = (48, 32), 0.5
    config.history_frames = SHAPE.history_frames
    config.map_layers = False
  params = rasterize.RasterParams.from_config(config)
  ego = [
      rasterize.channel_index(params, f"ego_{k}")
      for k in range(SHAPE.history_frames + 1)
  ]
  perturbed_raster = np.asarray(rasterize.rasterize_batch(out, params))[
      ..., ego
  ]
  driving_raster = np.asarray(rasterize.rasterize_batch(driving, params))[
      ..., ego
  ]
  assert (
      perturbed_raster[..., 0].sum() > 0 and perturbed_raster[..., -1].sum() > 0
  )
  # The current ego (at the origin in both) is the same raster bit for bit; the
  # history boxes are drawn from poses equal to 1e-4 m, and coverage rendering turns
  # that into coverage differences of the same order (fractions of a pixel area).
  np.testing.assert_array_equal(
      perturbed_raster[..., 0], driving_raster[..., 0]
  )
  np.testing.assert_allclose(
      perturbed_raster, driving_raster, atol=1e-4, rtol=0
  )


@pytest.mark.parametrize("solver", sorted(perturb.SOLVERS))
def test_future_is_feasible_from_the_perturbed_pose(solver):
  rng = np.random.default_rng(0)
  speeds = np.concatenate([[0.0, 0.3], rng.uniform(0, 15, BATCH - 2)])
  curvatures = rng.uniform(-0.2, 0.2, BATCH)
  batch = arc_samples(speeds, curvatures, seed=1)
  out = perturb.perturb_sample(batch, ALWAYS, jax.random.key(4), solver=solver)
  assert (np.abs(_offsets(out, batch)[:, 0]) > 0).all()
  # The expert state carries over: speed v and curvature k of the circle.
  # The circles have no acceleration: the first step's jerk is checked from 0.
  assert_feasible(
      _poses(out), speeds, curvatures, ALWAYS.limits, start_acceleration=0.0
  )
  np.testing.assert_array_equal(out.ego_future_valid, batch.ego_future_valid)


@pytest.mark.parametrize("solver", sorted(perturb.SOLVERS))
def test_rejoins_the_expert_when_the_offset_is_recoverable(solver):
  # Urban speeds (5-8 m/s), gentle curves (<= 1.3 m/s^2 of lateral
  # acceleration), offsets clipped to +-0.7 m, +-0.5 m, +-7.5 deg. Lateral and
  # yaw: with |v^2 kappa| <= L = 4 m/s^2 the sideways motion is a double
  # integrator; from an offset y0 and a sideways speed u = v theta away from the
  # path it takes u / L + 2 sqrt((y0 + u^2 / 2L) / L) to get back, 1.06 s at the
  # clip's worst corner (0.5 m, 7.5 deg, 8 m/s) < 1.2 s. Longitudinal: ramping the
  # acceleration in at J = 5 m/s^3 to A = 3 and holding it makes up 1.26 m in
  # 1.2 s; 0.7 m leaves room for the weight the fit puts on the earlier steps.
  # The end must be within 0.25 m (half a raster pixel) and 0.05 rad (the
  # heading error that drifts 0.25 m over the next 5 m).
  params = ALWAYS._replace(
      longitudinal_std_m=0.35, lateral_std_m=0.25, yaw_std_rad=math.pi / 48
  )
  rng = np.random.default_rng(2)
  batch = arc_samples(
      rng.uniform(5, 8, BATCH), rng.uniform(-0.02, 0.02, BATCH), seed=2
  )
  out = perturb.perturb_sample(batch, params, jax.random.key(5), solver=solver)
  offset = _offsets(out, batch)
  assert np.abs(offset[:, 2]).max() > math.radians(6)  # big ones are in there
  expert_xy, expert_yaw = _expert_in_new_frame(batch, offset)
  end_error = np.linalg.norm(
      out.ego_future_xy[:, -1] - expert_xy[:, -1], axis=-1
  )
  np.testing.assert_array_less(end_error, 0.25)
  yaw_error = np.angle(
      np.exp(1j * (out.ego_future_yaw[:, -1] - expert_yaw[:, -1]))
  )
  np.testing.assert_array_less(np.abs(yaw_error), 0.05)


@pytest.mark.parametrize("solver", sorted(perturb.SOLVERS))
def test_heads_back_to_the_expert_for_any_offset_within_the_clip(solver):
  # Offsets up to 2 std (3 m, 1 m, 60 deg) cannot always be undone in 1.2 s; the
  # target must still end nearer the expert than carrying on unperturbed would.
  rng = np.random.default_rng(3)
  speeds = rng.uniform(5, 12, BATCH)
  curvatures = rng.uniform(-0.04, 0.04, BATCH)
  batch = arc_samples(speeds, curvatures, seed=3)
  out = perturb.perturb_sample(batch, ALWAYS, jax.random.key(6), solver=solver)
  expert_xy, _ = _expert_in_new_frame(batch, _offsets(out, batch))
  carry_on, _, _ = ackermann.rollout(
      jnp.zeros((BATCH, T, 2)), speeds, curvatures, ALWAYS.limits
  )
  fitted = np.linalg.norm(out.ego_future_xy[:, -1] - expert_xy[:, -1], axis=-1)
  unperturbed = np.linalg.norm(carry_on[:, -1, :2] - expert_xy[:, -1], axis=-1)
  np.testing.assert_array_less(fitted, unperturbed)


@pytest.mark.parametrize("solver", sorted(perturb.SOLVERS))
def test_standing_ego_is_only_shifted_along_its_heading(solver):
  speeds = np.where(np.arange(BATCH) % 2 == 0, 0.0, 0.45)  # below min_speed 0.5
  batch = arc_samples(speeds, np.zeros(BATCH), seed=4)
  out = perturb.perturb_sample(batch, ALWAYS, jax.random.key(7), solver=solver)
  offset = _offsets(out, batch)
  np.testing.assert_allclose(offset[:, 1:], 0.0, atol=1e-4)
  assert np.abs(offset[:, 0]).max() > 1.0


@pytest.mark.parametrize("solver", sorted(perturb.SOLVERS))
def test_masked_future_steps_stay_zero(solver):
  batch = arc_samples(np.full(BATCH, 10.0), np.zeros(BATCH), seed=5)
  valid = np.arange(T)[None] < np.arange(BATCH)[:, None] % (T + 1)
  batch = batch.replace(
      ego_future_valid=valid,
      ego_future_xy=np.where(valid[..., None], batch.ego_future_xy, 0),
      ego_future_yaw=np.where(valid, batch.ego_future_yaw, 0),
  )
  out = perturb.perturb_sample(batch, ALWAYS, jax.random.key(8), solver=solver)
  np.testing.assert_array_equal(out.ego_future_valid, valid)
  assert (np.asarray(out.ego_future_xy)[~valid] == 0).all()
  assert (np.asarray(out.ego_future_yaw)[~valid] == 0).all()
  assert_feasible(_poses(out), 10.0, 0.0, ALWAYS.limits, valid=valid)


def test_vmapped_over_samples_equals_batched_call():
  batch = arc_samples(np.linspace(3, 12, BATCH), np.zeros(BATCH), seed=6)
  key = jax.random.key(9)
  batched = perturb.perturb_sample(batch, ALWAYS, key)
  keys = jax.random.split(key, BATCH)
  vmapped = jax.jit(jax.vmap(perturb.perturb_sample, in_axes=(0, None, 0)))(
      batch, ALWAYS, keys
  )
  for got, want in zip(jax.tree.leaves(vmapped), jax.tree.leaves(batched)):
    np.testing.assert_allclose(got, want, atol=1e-5)
  # About half the samples are perturbed at the default p = 0.5.
  half = perturb.perturb_sample(batch, ALWAYS._replace(probability=0.5), key)
  moved = np.any(np.asarray(half.ego_pose) != batch.ego_pose, axis=-1)
  assert 0.3 < moved.mean() < 0.7


@pytest.mark.parametrize("probability", [0.0, 0.3, 1.0])
def test_skipping_unperturbed_chunks_keeps_every_sample_to_the_bit(
    probability,
):
  # Chunks of 32, 16 and 16 samples; at p = 0.3 both quarters hold no
  # perturbed sample and are skipped, at p = 1 every chunk is fitted.
  batch = arc_samples(np.linspace(3, 12, BATCH), np.full(BATCH, 0.02), seed=4)
  params = ALWAYS._replace(probability=probability)
  keys = jax.random.split(jax.random.key(11), BATCH)

  def perturbed(skip):
    return jax.jit(
        lambda s, k: perturb.perturb_batch(s, params, k, skip_unperturbed=skip)
    )(batch, keys)

  every, skipping = perturbed(False), perturbed(True)
  for got, want in zip(jax.tree.leaves(skipping), jax.tree.leaves(every)):
    np.testing.assert_array_equal(got, want)
  moved = np.any(np.asarray(every.ego_pose) != batch.ego_pose, axis=-1).sum()
  if probability == 0.0:
    assert moved == 0
  elif probability == 1.0:
    assert moved == BATCH
  else:
    assert 0 < moved <= BATCH // 2


def test_batches_split_for_skipping_only_into_whole_vector_widths():
  assert perturb._chunk_sizes(64) == (32, 16, 16)
  assert perturb._chunk_sizes(128) == (64, 32, 32)
  for batch in (4, 10, 16, 48, 96):
    assert perturb._chunk_sizes(batch) == ()


def test_expert_start_motion_of_a_circle():
  batch = arc_samples([10.0, 4.0, 0.0], [0.1, -0.05, 0.0])
  speed, curvature, accel = perturb.expert_start_motion(batch)
  np.testing.assert_allclose(speed, [10.0, 4.0, 0.0], atol=1e-4)
  np.testing.assert_allclose(curvature, [0.1, -0.05, 0.0], atol=1e-4)
  np.testing.assert_allclose(accel, 0.0, atol=1e-2)
  # At the scene's end, the last history step is used instead, and no
  # acceleration can be told.
  ended = batch.replace(ego_future_valid=np.zeros((3, T), bool))
  speed, curvature, accel = perturb.expert_start_motion(ended)
  np.testing.assert_allclose(speed, [10.0, 4.0, 0.0], atol=1e-4)
  np.testing.assert_allclose(curvature, [0.1, -0.05, 0.0], atol=1e-4)
  np.testing.assert_array_equal(accel, 0.0)
  # The step into the current frame 10 % shorter: from 0.9 v to v in 0.1 s.
  slower = batch.ego_history_xy.copy()
  slower[:, 1] = batch.ego_history_xy[:, 1] * 0.9
  _, _, accel = perturb.expert_start_motion(
      batch.replace(ego_history_xy=slower)
  )
  np.testing.assert_allclose(accel, [10.0, 4.0, 0.0], atol=1e-2)


def test_from_config_reads_and_validates():
  config = base.get_config()
  params = perturb.PerturbParams.from_config(config.perturb)
  assert params == perturb.PerturbParams()  # the defaults mirror the config
  config.unlock()
  config.perturb.probability = 1.5
  with pytest.raises(ValueError, match=r"config\.perturb\.probability must be"):
    perturb.PerturbParams.from_config(config.perturb)
  config.perturb.probability = 0.5
  config.perturb.max_curvature = 0.0
  with pytest.raises(
      ValueError, match=r"config\.perturb\.max_curvature must be"
  ):
    perturb.PerturbParams.from_config(config.perturb)


def test_draw_offset_clips_and_gates_on_speed():
  keys = jax.random.split(jax.random.key(10), 1000)
  draw = jax.jit(jax.vmap(perturb.draw_offset, in_axes=(0, None, None)))
  std = np.array([1.5, 0.5, math.pi / 6], np.float32)
  moving = np.asarray(draw(keys, ALWAYS, 10.0)) / std
  # 2-std clip: about 4.6 % of normal draws lie beyond, so the clip is reached.
  np.testing.assert_allclose(np.abs(moving).max(axis=0), 2.0, rtol=1e-6)
  standing = np.asarray(draw(keys, ALWAYS, 0.49))
  np.testing.assert_array_equal(standing[:, 1:], 0.0)
  np.testing.assert_allclose(standing[:, 0] / std[0], moving[:, 0], rtol=1e-6)


def test_helpers_can_be_jitted():
  batch = arc_samples([10.0, 4.0], [0.1, -0.05])
  speed, curvature, _ = jax.jit(perturb.expert_start_motion)(batch)
  np.testing.assert_allclose(speed, [10.0, 4.0], atol=1e-4)
  one = jax.tree.map(lambda x: x[0], batch)
  offset = jnp.float32([1.0, -0.5, 0.2])
  moved = jax.jit(perturb.reframe)(one, offset)
  np.testing.assert_allclose(
      moved.agent_xy[one.agent_valid],
      geometry.to_frame(one.agent_xy[one.agent_valid], offset),
      atol=1e-5,
  )
  np.testing.assert_allclose(
      moved.ego_pose, geometry.compose(one.ego_pose, offset), atol=1e-5
  )


def test_unknown_solver_is_named():
  batch = arc_samples([10.0], [0.0])
  with pytest.raises(ValueError, match=r"config\.perturb\.solver must be"):
    perturb.perturb_sample(batch, ALWAYS, jax.random.key(0), solver="newton")


def test_solvers_agree_on_the_study_offsets():
  # Offsets up to the 2-std clip; the two solvers minimise the same cost, and
  # float rounding moves the chaotic fit on the hard, unrecoverable offsets
  # (measured: 6.7 cm on one sample turned 43 deg away, 1.9 cm on another),
  # well under a 0.5 m raster pixel; most targets agree to float rounding.
  rng = np.random.default_rng(3)
  batch = arc_samples(
      rng.uniform(5, 12, BATCH), rng.uniform(-0.04, 0.04, BATCH), seed=3
  )
  key = jax.random.key(6)
  autodiff = perturb.perturb_sample(batch, ALWAYS, key, solver="lm_autodiff")
  fast = perturb.perturb_sample(batch, ALWAYS, key, solver="lm_fast")
  np.testing.assert_array_equal(fast.ego_pose, autodiff.ego_pose)
  distance = np.linalg.norm(
      fast.ego_future_xy - autodiff.ego_future_xy, axis=-1
  ).max(axis=-1)
  np.testing.assert_array_less(distance, 0.1)
  assert np.mean(distance < 1e-3) > 0.9
