"""Closed-loop rollouts of a queue of scenes whose stopped slots are refilled."""

import functools

import jax
import numpy as np
import pytest

from avplan_jax.data import samples as samples_lib
from avplan_jax.evaluation import closed_loop
from avplan_jax.evaluation import reactive_agents
from avplan_jax.evaluation import scene_batching
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.testing import scene_factory
from benchmarks import bench_closed_loop
from configs import base
from tests.evaluation import test_closed_loop

SHAPE = test_closed_loop.SHAPE
RASTER = rasterize.RasterParams(raster_size=(32, 32), pixel_size=2.0)


@functools.lru_cache(maxsize=None)
def planner():
  """A random resnet_tiny's policy on 32 px rasters, so that the queue is
  checked with a batched forward pass."""
  return bench_closed_loop.tiny_policy(RASTER, SHAPE.future_frames, 4)


def params(max_steps=24, reactive=None):
  return closed_loop.ClosedLoopParams(
      sample_shape=SHAPE,
      start_frame=SHAPE.history_frames,
      max_steps=max_steps,
      max_deviation_m=1.5,
      reactive=reactive,
  )


def scenes():
  """Six scenes that a random planner leaves at different steps (fast ones
  stray sooner; two are short and end)."""
  made = []
  for i, speed in enumerate([2.0, 12.0, 5.0, 0.0, 9.0, 3.0]):
    frames = 14 if i in (2, 5) else 30
    made.append(
        scene_factory.straight_road_scene(
            num_frames=frames, padded_frames=30, speed=speed, scene_index=i
        )
    )
  return scene_batching.stack_scenes(made)


def rows(tree, index):
  return jax.tree.map(lambda x: np.asarray(x)[np.asarray(index)], tree)


def test_planner_predicts_each_sample_alone():
  # What makes a queue's rollouts those of plain batches: at a fixed batch
  # size, a sample's prediction depends neither on the other samples nor on
  # its place in the batch. If a model broke this, the queue's bits would move.
  policy = planner()
  batch = rows(scenes(), [0, 1, 4])
  state = jax.vmap(closed_loop.initial_state, in_axes=(0, None))(batch, 5)
  samples = jax.vmap(lambda s, f, p: samples_lib.build_sample(s, f, p, SHAPE))(
      batch, state.frame, state.pose
  )
  predict = jax.jit(policy)
  alone = np.asarray(predict(samples))
  swapped = np.asarray(predict(rows(samples, [2, 0, 1])))
  np.testing.assert_array_equal(swapped, alone[[2, 0, 1]])
  others = rows(samples, [0, 0, 0])
  np.testing.assert_array_equal(np.asarray(predict(others))[0], alone[0])
  assert np.abs(alone[1] - alone[0]).max() > 0  # the samples do differ


@pytest.mark.parametrize(
    "reactive",
    [None, reactive_agents.ReactiveParams.from_config(base.get_config().eval)],
)
def test_queue_gives_each_scene_the_rollout_of_its_batch(reactive):
  policy = planner()
  p = params(reactive=reactive)
  queue = scenes()
  valid = np.array([True, True, False, True, True, True])
  result = jax.jit(
      functools.partial(closed_loop.rollout_queue, policy, params=p, slots=2)
  )(queue, valid)
  batch_rollout = closed_loop.make_rollout_fn(policy, p)
  # The same scenes rolled out two at a time, as plain batches.
  for pair in ([0, 1], [3, 4], [5, 0]):
    expected = rows(batch_rollout(rows(queue, pair)), [0, 1])
    got = rows(result, pair)
    for i in range(1 if pair == [5, 0] else 2):
      test_closed_loop.assert_same_bits(rows(expected, i), rows(got, i))
  steps = np.asarray(result.final.steps)[valid]
  # The queue did refill: scenes stopped at different steps.
  assert len(set(steps.tolist())) > 2 and steps.min() < 20
  assert (
      np.asarray(result.final.reason) != closed_loop.StopReason.RUNNING
  ).all()
  # The invalid scene never ran: its result is its start.
  assert int(result.final.steps[2]) == 0 and not result.pose_valid[2].any()


def test_queue_start_states_round_as_in_a_batch_of_its_slots():
  # Start states computed over all 4 scenes of this queue rounded one agent's
  # speed 2e-7 away from those computed over batches of 2, as `rollout` does.
  rng = np.random.default_rng(0)
  made = scene_batching.stack_scenes(
      [bench_closed_loop.random_scene(rng, i, 12, 64, 32) for i in range(4)]
  )
  policy, p = planner(), params(max_steps=8)
  result = closed_loop.make_rollout_fn(policy, p, slots=2)(
      made, np.ones(4, bool)
  )
  batch_rollout = closed_loop.make_rollout_fn(policy, p)
  for pair in ([0, 1], [2, 3]):
    test_closed_loop.assert_same_bits(
        batch_rollout(rows(made, pair)), rows(result, pair)
    )


def test_queue_with_more_slots_than_scenes_and_no_steps():
  policy = planner()
  queue = rows(scenes(), [0, 1])
  result = closed_loop.make_rollout_fn(policy, params(), slots=4)(
      queue, np.ones(2, bool)
  )
  test_closed_loop.assert_same_bits(
      closed_loop.make_rollout_fn(policy, params())(queue), result
  )
  none = closed_loop.make_rollout_fn(policy, params(max_steps=0), slots=2)(
      queue, np.ones(2, bool)
  )
  assert none.poses.shape == (2, 0, 3)
  np.testing.assert_array_equal(none.final.steps, 0)


def test_simulate_outcomes_do_not_depend_on_the_queue_length():
  policy = planner()
  queue = scenes()
  listed = [rows(queue, i) for i in range(6)]
  found = {
      n: closed_loop.simulate(
          policy, scene_batching.batches(listed, 2), params(), queue_batches=n
      )
      for n in (1, 2, 5)
  }
  outcomes, metrics = found[1]
  for n in (2, 5):
    assert found[n][0] == outcomes
    # NaN rates (no collision to take a share of) compare as equal here.
    np.testing.assert_equal(found[n][1], metrics)
  assert [o["scene_index"] for o in outcomes] == list(range(6))
  assert metrics["num_scenes"] == 6


def test_stepper_reports_finished_scenes_and_rolls_out_the_queue():
  # One chunk per call: the loop goes back to the host every 8 steps.
  policy = planner()
  p = params()
  valid = np.array([True, True, False, True, True, True])
  whole = closed_loop.make_rollout_fn(policy, p, slots=2)(scenes(), valid)
  reported = []
  stepper = closed_loop.make_queue_stepper(policy, p, 2, chunks_per_call=1)
  stepped = stepper(scenes(), valid, reported.append)
  test_closed_loop.assert_same_bits(whole, stepped)
  # 24 steps: at least 3 calls; the count only grows, to the 5 valid scenes.
  assert len(reported) >= 3 and reported == sorted(reported)
  assert reported[-1] == 5 and reported[0] < 5


def test_simulate_keeps_the_driven_path_of_each_scene():
  queue = scenes()
  listed = [rows(queue, i) for i in range(6)]
  paths = {}
  outcomes, _ = closed_loop.simulate(
      planner(), scene_batching.batches(listed, 4), params(), paths=paths
  )
  assert sorted(paths) == list(range(6))
  for record in outcomes:
    path = paths[record["scene_index"]]
    assert path.shape == (record["steps"], 3) and path.dtype == np.float32


def test_queues_group_batches_and_pad_the_last_one():
  listed = [
      scene_factory.straight_road_scene(num_frames=10, scene_index=i)
      for i in range(5)
  ]
  made = list(scene_batching.queues(scene_batching.batches(listed, 2), 2))
  assert [count for _, _, count in made] == [2, 1]
  (first, first_valid, _), (last, last_valid, _) = made
  np.testing.assert_array_equal(first.scene_index, [0, 1, 2, 3])
  assert first_valid.all()
  # The last batch ([4, 4 invalid]) is followed by an invalid copy of itself.
  np.testing.assert_array_equal(last.scene_index, [4, 4, 4, 4])
  np.testing.assert_array_equal(last_valid, [True, False, False, False])
  assert last.ego_xy.shape == first.ego_xy.shape
  with pytest.raises(ValueError, match="batches_per_queue=0"):
    next(scene_batching.queues(iter([]), 0))
