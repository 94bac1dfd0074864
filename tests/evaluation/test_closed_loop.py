"""Closed-loop rollouts on hand-made scenes with outcomes derived by hand."""

import math

import jax
import numpy as np
import pytest

from avplan_jax.data import samples as samples_lib
from avplan_jax.data import structs
from avplan_jax.evaluation import closed_loop
from avplan_jax.evaluation import collision
from avplan_jax.evaluation import policies
from avplan_jax.evaluation import reactive_agents
from avplan_jax.evaluation import scene_batching
from avplan_jax.testing import scene_factory
from configs import base
from tests import shared_data

REAL_SCENE = str(shared_data.L5_SAMPLE_DIR)
SHAPE = samples_lib.SampleShape(
    history_frames=1,
    future_frames=12,
    max_agents=3,
    max_lanes=2,
    max_crosswalks=1,
)


# The IDM settings of the base config (their one home).
REACTIVE = reactive_agents.ReactiveParams.from_config(base.get_config().eval)


def params(window=-1, max_steps=39, max_deviation_m=4.0, reactive=None):
  return closed_loop.ClosedLoopParams(
      sample_shape=SHAPE,
      start_frame=0,
      max_steps=max_steps,
      max_deviation_m=max_deviation_m,
      reference_window_frames=window,
      reactive=reactive,
  )


def run(policy, scenes, p):
  return closed_loop.make_rollout_fn(policy, p)(
      scene_batching.stack_scenes(scenes)
  )


def outcome(result, i=0):
  return closed_loop.scene_outcomes(
      result.final, np.arange(len(result.pose_valid)), result.scene_steps
  )[i]


def circle_scene(radius=20.0, speed=5.0, num_frames=40):
  """Ego on a left-turning circle; the agents are parked far away."""
  scene = scene_factory.straight_road_scene(num_frames=num_frames)
  theta = speed * np.arange(num_frames, dtype=np.float64) / 10.0 / radius
  ego_xy = np.stack([radius * np.sin(theta), radius * (1 - np.cos(theta))], -1)
  agent_xy = np.array(scene.agent_xy)
  agent_xy[:] = (0.0, 200.0)
  return scene.replace(
      ego_xy=ego_xy.astype(np.float32),
      ego_yaw=theta.astype(np.float32),
      agent_xy=agent_xy,
  )


def parked_agent_scene(agent_x, agent_speed=0.0, ego_speed=10.0, first_frame=0):
  """Ego log along +x; agent 0 in the ego's lane at x = agent_x + agent_speed*t,
  seen only from `first_frame` on (a late arrival); agents 1, 2 next lane."""
  scene = scene_factory.straight_road_scene(num_frames=40, speed=ego_speed)
  agent_xy, valid = np.array(scene.agent_xy), np.array(scene.agent_valid)
  agent_xy[:, 0, 0] = agent_x + agent_speed * np.arange(40) / 10.0
  agent_xy[:, 0, 1] = 0.0
  valid[:first_frame, 0] = False
  return scene.replace(agent_xy=agent_xy, agent_valid=valid)


def test_expert_replay_completes_without_collision_or_deviation():
  result = run(
      policies.expert_replay_policy,
      [scene_factory.straight_road_scene(speed=10.0), circle_scene()],
      params(),
  )
  # 39 steps of 1 m; 39 chords of a 0.025 rad arc of radius 20 m.
  for i, distance in enumerate([39.0, 39 * 2 * 20.0 * math.sin(0.025 / 2)]):
    o = outcome(result, i)
    assert (
        o["stop_reason"] == "end" and o["steps"] == 39 and o["stop_frame"] == 39
    )
    assert o["collision_type"] == "none" and o["collision_track_id"] == -1
    assert o["max_deviation_m"] < 1e-4
    np.testing.assert_allclose(o["distance_m"], distance, rtol=1e-5)
  # On the circle the simulated poses are the logged ones.
  scene = circle_scene()
  np.testing.assert_allclose(
      result.poses[1, :, :2], scene.ego_xy[1:], atol=1e-4
  )
  np.testing.assert_allclose(
      result.poses[1, :, 2], scene.ego_yaw[1:], atol=1e-5
  )
  assert result.pose_valid.all()


@pytest.mark.parametrize(
    "window, expected_reason, expected_steps",
    [
        # The whole path contains the start point: a stopped ego never leaves it.
        (-1, "end", 39),
        # Time-aligned: the expert is 0.3 k m ahead after k steps; 0.3 k > 4 at k = 14.
        (0, "off_reference", 14),
        # Within +-5 frames the nearest path point is 0.3 (k - 5) m ahead: k = 19.
        (5, "off_reference", 19),
    ],
)
def test_stand_still_stopped_off_reference(
    window, expected_reason, expected_steps
):
  scene = scene_factory.straight_road_scene(speed=3.0)
  result = run(policies.stand_still_policy, [scene], params(window))
  o = outcome(result)
  assert o["stop_reason"] == expected_reason and o["steps"] == expected_steps
  assert o["distance_m"] == 0.0
  np.testing.assert_array_equal(
      result.pose_valid[0], np.arange(39) < expected_steps
  )
  if window >= 0:
    np.testing.assert_allclose(
        o["max_deviation_m"], 0.3 * (expected_steps - window), atol=1e-5
    )


def test_planner_sees_the_driven_history_not_the_log():
  # Standing still for 10 steps: the driven path is the start pose up to frame
  # 10 and the log after it; the sample at frame 10 has an all-zero history.
  scene = scene_factory.straight_road_scene(speed=3.0)
  result = run(policies.stand_still_policy, [scene], params(max_steps=10))
  final = jax.tree.map(lambda x: x[0], result.final)
  np.testing.assert_array_equal(final.driven_xy[:11], 0.0)
  np.testing.assert_allclose(final.driven_xy[11:], scene.ego_xy[11:])
  build = jax.jit(samples_lib.build_sample, static_argnames="shape")
  sample = build(
      closed_loop.driven_scene(scene, final),
      final.frame,
      final.pose,
      shape=SHAPE,
  )
  np.testing.assert_array_equal(sample.ego_history_xy, 0.0)
  # The expert future is still the log, seen from the stopped ego.
  np.testing.assert_allclose(
      sample.ego_future_xy[:, 0], 0.3 * np.arange(11, 23), atol=1e-5
  )


def test_policy_driving_into_parked_agent_has_front_collision():
  # Agent parked at x = 20 (rear at 17.75), seen from frame 5 on. The policy
  # drives 2 m per step; its front (x + 2.435) passes 17.75 at step 8.
  scene = parked_agent_scene(agent_x=20.0, first_frame=5)
  result = run(policies.constant_velocity_policy(20.0), [scene], params())
  o = outcome(result)
  assert o["stop_reason"] == "collision" and o["steps"] == 8
  assert o["collision_type"] == "front" and o["collision_track_id"] == 100
  np.testing.assert_allclose(o["distance_m"], 16.0, rtol=1e-5)


def test_stopped_ego_rear_ended_by_follower():
  # Ego log and policy stand still; agent from x = -20 at 5 m/s (0.5 m/frame).
  # Its front (x + 2.25) passes the ego's rear (-2.435) when 0.5 k > 15.315: k = 31.
  scene = parked_agent_scene(agent_x=-20.0, agent_speed=5.0, ego_speed=0.0)
  o = outcome(run(policies.stand_still_policy, [scene], params()))
  assert o["stop_reason"] == "collision" and o["steps"] == 31
  assert o["collision_type"] == "rear"


def following_scene():
  """The expert drives on at 5 m/s; agent 0 follows it 20 m behind (centres)
  and agent 1 follows agent 0 15 m behind, all in the ego's lane."""
  scene = parked_agent_scene(agent_x=-20.0, agent_speed=5.0, ego_speed=5.0)
  agent_xy = np.array(scene.agent_xy)
  agent_xy[:, 1, 0] = -35.0 + 0.5 * np.arange(40)
  agent_xy[:, 1, 1] = 0.0
  return scene.replace(agent_xy=agent_xy)


def test_stopped_ego_rear_ended_with_log_replay_not_with_reactive_agents():

  config = base.get_config()
  assert closed_loop.agent_modes(config.eval) == ("log_replay",)
  with config.unlocked():
    config.eval.closed_loop_agents = "both"
  scene = following_scene()
  outcomes, metrics = closed_loop.simulate_agent_modes(
      policies.stand_still_policy,
      lambda: scene_batching.batches([scene], 1),
      params(reactive=REACTIVE),
      closed_loop.agent_modes(config.eval),
  )
  assert list(outcomes) == ["log_replay", "reactive"]
  replay, reactive = outcomes["log_replay"][0], outcomes["reactive"][0]
  # As in the stopped-log case: the follower's front meets the rear at k = 31;
  # the ego (0 m/s) was slower than the expert (5 m/s): a passive rear collision.
  assert replay["stop_reason"] == "collision" and replay["steps"] == 31
  assert replay["collision_type"] == "rear" and replay["passive_rear"]
  np.testing.assert_allclose(
      replay["collision_expert_speed_mps"], 5.0, rtol=1e-5
  )
  assert replay["collision_ego_speed_mps"] == 0.0
  assert reactive["stop_reason"] == "end" and reactive["steps"] == 39
  # Log replay unprefixed (the study's setting), reactive agents "reactive_".
  assert metrics["agents"] == "log_replay"
  assert metrics["collisions_rear"] == 1 and metrics["collision_rate"] == 1 / 39
  assert metrics["collision_rate_per_simulated_step"] == 1 / 31
  assert metrics["passive_rear_collision_share"] == 1.0
  assert metrics["reactive_collisions"] == 0
  assert metrics["reactive_collision_rate"] == 0.0
  assert metrics["reactive_simulated_steps"] == 39
  with config.unlocked():
    config.eval.closed_loop_agents = "idm"
  with pytest.raises(ValueError, match="closed_loop_agents='idm'"):
    closed_loop.agent_modes(config.eval)


def test_reactive_mode_without_reactive_params_is_refused():
  # The IDM settings come from config.eval only: no silent fallback set.
  with pytest.raises(ValueError, match=r"reactive=True"):
    closed_loop.simulate_agent_modes(
        policies.stand_still_policy,
        lambda: scene_batching.batches([following_scene()], 1),
        params(),
        ("log_replay", "reactive"),
    )
  with pytest.raises(TypeError):  # no defaults of its own to fall back on
    reactive_agents.ReactiveParams()


def test_reactive_followers_brake_for_a_stopped_ego_and_each_other():
  scene = following_scene()
  result = run(policies.stand_still_policy, [scene], params(reactive=REACTIVE))
  assert outcome(result)["stop_reason"] == "end"
  agents = jax.tree.map(lambda x: np.asarray(x[0]), result.final.agents)
  # Both followers brake (agent 1 for agent 0, which is nearer than logged),
  # never move backwards or ahead of their logs, and stop with room left.
  x0, x1 = agents.xy[:, 0, 0], agents.xy[:, 1, 0]
  assert np.all(np.diff(x0) >= 0) and np.all(np.diff(x1) >= 0)
  assert np.all(x0 <= scene.agent_xy[:, 0, 0] + 1e-5)
  assert np.all(x1 <= scene.agent_xy[:, 1, 0] + 1e-5)
  ego_rear, half_car = -structs.EGO_LENGTH_M / 2, 4.5 / 2
  # IDM closes in on its standstill gap s0 = 2 m from above: 2.35 m at the end.
  assert (
      REACTIVE.min_gap_m
      < ego_rear - (x0[-1] + half_car)
      < REACTIVE.min_gap_m + 1
  )
  assert agents.speed[0] < 1.0  # from 5 m/s
  assert REACTIVE.min_gap_m < (x0[-1] - half_car) - (x1[-1] + half_car)
  assert x1[-1] < scene.agent_xy[-1, 1, 0] - 0.5 and agents.speed[1] < 5.0 - 1.0
  # The agent in the next lane is not in anyone's corridor: exactly its log.
  np.testing.assert_array_equal(agents.xy[:, 2], scene.agent_xy[:, 2])


def free_road_scene():
  """Agent 0 weaves and changes speed in the lane right of the ego with nothing
  ahead; agents 1 and 2 queue left of it 10 m apart (a 5.5 m gap, shorter than
  IDM's desired 7 m at 5 m/s)."""
  scene = scene_factory.straight_road_scene(speed=10.0)
  t = np.arange(40) / 10.0
  x = 30.0 + 3.0 * t + 1.5 * t**2 - 0.4 * t**3
  y = -3.5 - 0.5 * np.sin(1.5 * t)
  vx, vy = 3.0 + 3.0 * t - 1.2 * t**2, -0.75 * np.cos(1.5 * t)
  agent_xy, yaw = np.array(scene.agent_xy), np.array(scene.agent_yaw)
  velocity = np.array(scene.agent_velocity)
  agent_xy[:, 0] = np.stack([x, y], -1)
  yaw[:, 0] = np.arctan2(vy, vx)
  velocity[:, 0] = np.stack([vx, vy], -1)
  return scene.replace(
      agent_xy=agent_xy.astype(np.float32),
      agent_yaw=yaw.astype(np.float32),
      agent_velocity=velocity.astype(np.float32),
  )


def test_reactive_agents_with_free_road_reproduce_their_log_exactly():
  scene = free_road_scene()
  result = run(policies.stand_still_policy, [scene], params(reactive=REACTIVE))
  assert outcome(result)["stop_reason"] == "end"
  agents = jax.tree.map(lambda x: np.asarray(x[0]), result.final.agents)
  np.testing.assert_array_equal(agents.xy, scene.agent_xy)
  np.testing.assert_array_equal(agents.yaw, scene.agent_yaw)
  np.testing.assert_array_equal(agents.velocity, scene.agent_velocity)


def test_pose_at_progress_interpolates_the_logged_path():
  xy = np.zeros((5, 1, 2), np.float32)
  xy[:, 0] = [(0, 0), (1, 0), (1, 0), (1, 2), (1, 2)]  # a stop at frame 1-2
  yaw = np.array([0, 0, 0, np.pi / 2, np.pi / 2], np.float32)[:, None]
  valid = np.array([True, True, False, True, True])[:, None]  # frame 2 unseen
  scene = scene_factory.straight_road_scene(num_frames=5, num_agents=1).replace(
      agent_xy=xy, agent_yaw=yaw, agent_valid=valid
  )
  paths = reactive_agents.logged_paths(scene)
  np.testing.assert_allclose(paths.progress[:, 0], [0, 1, 1, 3, 3])
  pose = jax.jit(reactive_agents.pose_at_progress)
  np.testing.assert_allclose(
      pose(paths, np.array([0.5]))[0], [0.5, 0, 0], atol=1e-6
  )
  np.testing.assert_allclose(
      pose(paths, np.array([2.0]))[0], [1, 1, np.pi / 4], atol=1e-6
  )


def _weaving_policy(samples):
  """Depends on the sample: the expert future pushed left, turned a little."""
  expert = policies.expert_replay_policy(samples)
  return expert + np.array([0.0, 0.15, 0.03], np.float32)


def test_vmapped_rollout_equals_per_scene_loop():
  # With reactive agents, so that their state is part of what must agree; the
  # log-replay branch only reads the log.
  scenes = [
      scene_factory.straight_road_scene(speed=10.0),
      scene_factory.straight_road_scene(
          num_frames=20, padded_frames=40, speed=3.0
      ),
      following_scene(),
  ]
  p = params(window=3, max_steps=24, reactive=REACTIVE)
  batched = run(_weaving_policy, scenes, p)

  @jax.jit
  def one_step(scene, state):
    # The same functions, one unbatched scene at a time.
    sample = samples_lib.build_sample(
        closed_loop.driven_scene(scene, state), state.frame, state.pose, SHAPE
    )
    predicted = _weaving_policy(jax.tree.map(lambda x: x[None], sample))[0]
    return closed_loop.advance(scene, state, predicted, p)

  for i, scene in enumerate(scenes):
    state = closed_loop.initial_state(scene, 0)
    poses = []
    for _ in range(p.max_steps):
      state = one_step(scene, state)
      poses.append(np.asarray(state.pose))
    state = closed_loop.finish(state)
    final = jax.tree.map(lambda x, i=i: x[i], batched.final)
    for name in (
        "reason",
        "steps",
        "frame",
        "collision_type",
        "collision_track_id",
    ):
      assert getattr(state, name) == getattr(final, name), name
    np.testing.assert_allclose(state.distance_m, final.distance_m, rtol=1e-5)
    np.testing.assert_allclose(np.stack(poses), batched.poses[i], atol=1e-4)
    np.testing.assert_allclose(
        state.agents.xy, batched.final.agents.xy[i], atol=1e-4
    )
  # The scenes behave differently: the 20-frame one ends at its last frame.
  assert int(batched.final.steps[1]) == 19
  assert int(batched.final.reason[1]) == closed_loop.StopReason.END


def test_reference_deviation_measures_to_segments():
  ego_xy = np.stack([np.arange(40.0), np.zeros(40)], -1).astype(np.float32)
  valid = np.arange(40) < 40
  dev = jax.jit(
      closed_loop.reference_deviation, static_argnames="window_frames"
  )
  # Between two logged centres: the segment distance, not sqrt(0.5^2 + 3^2).
  assert dev(np.array([10.5, 3.0]), ego_xy, valid, 0, window_frames=-1) == 3.0
  assert dev(np.array([45.0, 0.0]), ego_xy, valid, 0, window_frames=-1) == 6.0
  np.testing.assert_allclose(
      dev(np.array([0.0, 0.0]), ego_xy, valid, 5, window_frames=0), 5.0
  )
  np.testing.assert_allclose(
      dev(np.array([0.0, 0.0]), ego_xy, valid, 5, window_frames=2), 3.0
  )
  # Padding frames are not part of the path.
  np.testing.assert_allclose(
      dev(
          np.array([39.0, 0.0]), ego_xy, np.arange(40) < 30, 0, window_frames=-1
      ),
      10.0,
  )


def test_metrics_from_outcomes():
  def record(reason, steps, distance, kind="none", passive=False):
    return {
        "stop_reason": reason,
        "steps": steps,
        "scene_steps": 50,
        "distance_m": distance,
        "collision_type": kind,
        "passive_rear": passive,
    }

  outcomes = [
      record("collision", 10, 100.0, "front"),
      record("collision", 20, 200.0, "rear", passive=True),
      record("off_reference", 30, 300.0),
      record("end", 40, 400.0),
  ]
  m = closed_loop.closed_loop_metrics(outcomes)
  assert m["num_scenes"] == 4 and m["distance_m"] == 1000.0
  assert m["simulated_steps"] == 100 and m["scene_steps"] == 200
  # The study's rate counts every step of every scene; the other only the
  # simulated ones (scenes that stopped early shrink it).
  assert m["collisions"] == 2 and m["collision_rate"] == 0.01
  assert m["collision_rate_per_simulated_step"] == 0.02
  assert m["collisions_front"] == 1 and m["collisions_side"] == 0
  assert m["collision_rate_rear"] == 0.005
  assert m["collision_rate_rear_per_simulated_step"] == 0.01
  assert m["off_reference"] == 1 and m["completed"] == 1
  assert m["off_reference_rate"] == 0.005
  assert m["off_reference_rate_per_simulated_step"] == 0.01
  assert m["passive_rear_collisions"] == 1
  assert m["passive_rear_collision_share"] == 0.5
  # 2 collisions in 1 km = 2000 per 1000 km.
  assert m["collisions_per_1000km"] == 2000.0
  # The passive rear stop counts as reached; the expert's distances are not
  # in these records, so progress is unknown.
  assert m["reached"] == 2 and m["completion"] == 0.5
  assert m["driving_after_5s"] == 2 and m["driving_after_5s_share"] == 0.5
  assert math.isnan(m["progress"])
  assert math.isnan(closed_loop.closed_loop_metrics([])["collision_rate"])


def test_completion_short_horizon_and_progress():
  def record(reason, steps, passive=False):
    return {
        "scene_index": steps,
        "stop_reason": reason,
        "steps": steps,
        "scene_steps": 200,
        "distance_m": 10.0,
        "collision_type": "rear" if passive else "front",
        "passive_rear": passive,
        "expert_distance_m": 40.0,
        "expert_distance_simulated_m": 20.0,
    }

  outcomes = [
      record("collision", 50),  # stopped at 5.0 s: not driving after 5 s
      record("off_reference", 51),  # stopped after 5 s
      record("collision", 20, passive=True),  # counts as reached
      record("end", 200),
  ]
  m = closed_loop.closed_loop_metrics(outcomes)
  assert m["completed"] == 1  # unchanged: only the scene that ran to its end
  assert m["reached"] == 2 and m["completion"] == 0.5
  assert m["driving_after_5s"] == 3 and m["driving_after_5s_share"] == 0.75
  assert m["progress"] == 40.0 / 160.0
  assert m["progress_simulated"] == 40.0 / 80.0
  per_scene = closed_loop.per_scene_counts(outcomes)
  assert per_scene["stop_reason"] == [
      "collision",
      "off_reference",
      "collision",
      "end",
  ]
  assert per_scene["simulated_steps"] == [50, 51, 20, 200]
  assert per_scene["passive_rear"] == [0, 0, 1, 0]
  assert per_scene["reached"] == [0, 0, 1, 1]
  assert per_scene["distance_m"] == [10.0] * 4
  assert per_scene["expert_distance_m"] == [40.0] * 4


def test_expert_distances_count_the_steps_from_the_start_frame():
  # Two scenes of 6 frames: 1 m per step, and 2 m per step.
  xs = np.arange(6.0)[None, :] * np.array([[1.0], [2.0]])
  ego_xy = np.stack([xs, np.zeros_like(xs)], -1)
  np.testing.assert_allclose(
      closed_loop.expert_distances(ego_xy, 1, [4, 2]), [4.0, 4.0]
  )
  np.testing.assert_allclose(
      closed_loop.expert_distances(ego_xy, 0, [0, 5]), [0.0, 10.0]
  )


def test_per_scene_counts_read_scene_steps_where_present():
  outcomes = [
      {"scene_index": 4, "stop_reason": "collision", "steps": 10},
      {
          "scene_index": 1,
          "stop_reason": "off_reference",
          "steps": 30,
          "scene_steps": 240,
      },
      {"scene_index": 2, "stop_reason": "end", "steps": 40},
  ]
  counts = closed_loop.per_scene_counts(outcomes)
  # No distances in these records: NaN, which == cannot compare.
  for key in ("distance_m", "expert_distance_m"):
    values = counts.pop(key)
    assert len(values) == 3 and all(math.isnan(d) for d in values)
  assert counts == {
      "scene_index": [4, 1, 2],
      "collisions": [1, 0, 0],
      "off_reference": [0, 1, 0],
      "simulated_steps": [10, 30, 40],
      "scene_steps": [10, 240, 40],
      "stop_reason": ["collision", "off_reference", "end"],
      "passive_rear": [0, 0, 0],
      "reached": [0, 0, 1],
  }


def test_simulate_batches_and_drops_padding():
  scenes = [
      scene_factory.straight_road_scene(speed=3.0, scene_index=i)
      for i in range(3)
  ]
  outcomes, metrics = closed_loop.simulate(
      policies.stand_still_policy,
      scene_batching.batches(scenes, 2),
      params(window=0),
  )
  assert [o["scene_index"] for o in outcomes] == [0, 1, 2]
  assert metrics["num_scenes"] == 3 and metrics["off_reference"] == 3
  assert (
      metrics["simulated_steps"] == 3 * 14 and metrics["scene_steps"] == 3 * 39
  )
  assert metrics["off_reference_rate"] == 1 / 39
  assert metrics["off_reference_rate_per_simulated_step"] == 1 / 14


def test_batches_pad_with_invalid_repeats():
  scenes = [scene_factory.straight_road_scene(scene_index=i) for i in range(3)]
  (first, first_valid), (last, last_valid) = scene_batching.batches(scenes, 2)
  np.testing.assert_array_equal(first.scene_index, [0, 1])
  np.testing.assert_array_equal(last.scene_index, [2, 2])
  np.testing.assert_array_equal(last_valid, [True, False])
  assert first_valid.all() and first.ego_xy.shape == (2, 40, 2)


def test_stack_scenes_names_mismatched_field():
  with pytest.raises(ValueError, match=r"agent_xy.*scene 7"):
    scene_batching.stack_scenes(
        [
            scene_factory.straight_road_scene(num_agents=3),
            scene_factory.straight_road_scene(num_agents=2, scene_index=7),
        ]
    )


def test_params_from_config():

  config = base.get_config()
  p = closed_loop.ClosedLoopParams.from_config(config, num_frames=248)
  assert p.max_steps == 247 and p.max_deviation_m == 4.0
  assert p.reference_window_frames == -1 and p.sample_shape.max_agents == 64
  assert p.reactive is None
  reactive = closed_loop.ClosedLoopParams.from_config(
      config, 248, reactive=True
  )
  assert reactive.reactive == reactive_agents.ReactiveParams(
      max_accel_mps2=2.0,
      comfortable_brake_mps2=3.0,
      min_gap_m=2.0,
      time_headway_s=1.0,
      lookahead_m=50.0,
      stop_at_lights=True,
  )
  with config.unlocked():
    config.eval.closed_loop_start_frame = 247
  with pytest.raises(ValueError, match="closed_loop_start_frame=247"):
    closed_loop.ClosedLoopParams.from_config(config, num_frames=248)


def test_collision_type_enum_matches_outcome_names():
  assert [t.name.lower() for t in collision.CollisionType] == [
      "none",
      "front",
      "side",
      "rear",
  ]
  assert structs.EGO_LENGTH_M / 6 < 2.435


@shared_data.needs_l5_sample
def test_expert_replay_on_real_l5_scene_never_collides():
  # Real AV-grade perception: 247 steps with every filtered agent checked.
  from avplan_jax.data import datasets

  config = base.get_config()
  with config.unlocked():
    config.data.max_agents, config.data.max_lanes = 8, 4
  scene = datasets.open_scene_source(REAL_SCENE, config).read_scene(0)
  assert (
      int(scene.agent_valid[1:].any(-1).sum()) == 247
  )  # agents in every frame
  p = closed_loop.ClosedLoopParams.from_config(
      config, scene.ego_yaw.shape[0], reactive=True
  )
  outcomes, metrics = closed_loop.simulate_agent_modes(
      policies.expert_replay_policy,
      lambda: scene_batching.batches([scene], 1),
      p,
      ("log_replay", "reactive"),
  )
  for mode in ("log_replay", "reactive"):
    assert outcomes[mode][0]["stop_reason"] == "end", mode
    assert outcomes[mode][0]["steps"] == 247
    assert outcomes[mode][0]["max_deviation_m"] < 1e-3
  assert metrics["collisions"] == 0 and metrics["distance_m"] > 200.0
  assert metrics["reactive_collisions"] == 0


def test_expert_replay_on_synthetic_validation_never_collides(tmp_path):
  from avplan_jax.data import datasets
  from avplan_jax.synthetic.city import city_map
  from avplan_jax.synthetic.dataset import generate

  out = generate.generate_dataset(
      str(tmp_path / "val"),
      4 / generate.SCENES_PER_HOUR,
      seed=5,
      block_scenes=4,
      frames_per_scene=40,
      warmup_frames=10,
      progress=False,
      map_params=city_map.MapParams(columns=5, rows=5),
  )
  config = base.get_config()
  with config.unlocked():
    config.data.max_agents, config.data.max_lanes = 8, 4
    config.data.max_scene_agents, config.data.max_scene_lanes = 128, 64
    config.data.max_scene_frames = 40
  source = datasets.open_scene_source(out, config)
  scenes = [source.read_scene(i) for i in range(source.num_scenes)]
  p = closed_loop.ClosedLoopParams.from_config(
      config, scenes[0].ego_yaw.shape[0], reactive=True
  )
  outcomes, metrics = closed_loop.simulate_agent_modes(
      policies.expert_replay_policy,
      lambda: scene_batching.batches(scenes, 4),
      p,
      ("log_replay", "reactive"),
  )
  for prefix in ("", "reactive_"):
    assert metrics[prefix + "num_scenes"] == 4
    assert metrics[prefix + "completed"] == 4
    assert metrics[prefix + "simulated_steps"] == 4 * 39
    assert metrics[prefix + "collisions"] == 0
    assert metrics[prefix + "off_reference"] == 0
  assert max(o["max_deviation_m"] for o in outcomes["log_replay"]) < 1e-3


def test_idm_acceleration_cap_keeps_the_logged_gap():
  p = REACTIVE
  idm = jax.jit(reactive_agents.idm_acceleration, static_argnames="params")
  # 5 m/s behind a stopped obstacle: s* = 2 + 5 + 25 / (2 sqrt 6) = 12.10 m.
  desired = 7.0 + 25.0 / (2.0 * math.sqrt(6.0))
  np.testing.assert_allclose(
      idm(5.0, 20.0, 0.0, np.inf, params=p),
      2.0 * (1 - (desired / 20.0) ** 2),
      rtol=1e-5,
  )
  # At the logged gap (5.5 m < s*) it does not brake; nearer than logged it does.
  assert idm(5.0, 5.5, 5.0, 5.5, params=p) == 0.0
  assert idm(5.0, 5.0, 5.0, 5.5, params=p) < 0.0
  # Free road, and a logged overlap (cap <= 0): a_max.
  assert idm(5.0, np.inf, 0.0, np.inf, params=p) == 2.0
  assert idm(0.0, 0.5, 0.0, -0.3, params=p) == 2.0


def with_empty_slots(scene, agents, lanes):
  """`scene` padded with never-valid agent slots up to `agents` and empty lane
  chunks up to `lanes`, as scene records are."""

  def pad(x, axis, size, value=0):
    widths = [(0, 0)] * np.ndim(x)
    widths[axis] = (0, size - np.shape(x)[axis])
    return np.pad(np.asarray(x), widths, constant_values=value)

  per_frame = {
      name: pad(getattr(scene, name), 1, agents)
      for name in (
          "agent_xy",
          "agent_yaw",
          "agent_extent",
          "agent_velocity",
          "agent_label",
          "agent_label_prob",
          "agent_valid",
      )
  }
  road = scene.map
  return scene.replace(
      **per_frame,
      agent_track_id=pad(scene.agent_track_id, 0, agents, -1),
      lane_state=pad(scene.lane_state, 1, lanes),
      map=road.replace(
          lane_left=pad(road.lane_left, 0, lanes),
          lane_right=pad(road.lane_right, 0, lanes),
          lane_valid=pad(road.lane_valid, 0, lanes),
          lane_state=pad(road.lane_state, 0, lanes),
      ),
  )


def assert_same_bits(expected, actual):
  leaves = jax.tree_util.tree_leaves_with_path(expected)
  assert len(leaves) == len(jax.tree_util.tree_leaves(actual))
  for (path, want), got in zip(leaves, jax.tree_util.tree_leaves(actual)):
    np.testing.assert_array_equal(
        np.asarray(got), np.asarray(want), err_msg=jax.tree_util.keystr(path)
    )


def test_rollout_equals_full_scan_with_paths_found_every_step():
  # The rollout finds the agents' logged paths once and stops early; the
  # reference is a scan over every step that finds them in every `advance`.
  scenes = scene_batching.stack_scenes(
      [
          scene_factory.straight_road_scene(speed=10.0),
          scene_factory.straight_road_scene(
              num_frames=20, padded_frames=40, speed=3.0
          ),
          following_scene(),
      ]
  )
  p = params(window=3, max_steps=30, reactive=REACTIVE)

  @jax.jit
  def every_step_finds_paths(scenes):
    start = jax.vmap(closed_loop.initial_state, in_axes=(0, None))(scenes, 0)

    def body(state, _):
      state = closed_loop.rollout_step(_weaving_policy, scenes, state, p)
      return state, state.pose

    final, poses = jax.lax.scan(body, start, None, length=p.max_steps)
    return closed_loop.finish(final), poses.transpose(1, 0, 2)

  result = closed_loop.make_rollout_fn(_weaving_policy, p)(scenes)
  full = jax.jit(
      lambda s: closed_loop.rollout_full_scan(_weaving_policy, s, p)
  )(scenes)
  assert_same_bits(full, result)
  final, poses = every_step_finds_paths(scenes)
  assert_same_bits(final, result.final)
  np.testing.assert_array_equal(poses, result.poses)
  # The 20-frame scene ends long before the budget; others run on.
  assert int(result.final.steps[1]) == 19


def test_padded_size_doubles_from_the_sample_size():
  assert scene_batching.padded_size(84, 64, 512) == 128
  assert scene_batching.padded_size(347, 96, 768) == 384
  assert scene_batching.padded_size(0, 64, 512) == 64
  assert scene_batching.padded_size(600, 64, 512) == 512
  assert scene_batching.padded_size(10, 64, 32) == 32


@pytest.mark.parametrize("reactive", [None, REACTIVE])
def test_trimmed_empty_slots_give_the_same_rollout(reactive):
  scenes = scene_batching.stack_scenes(
      [
          with_empty_slots(following_scene(), agents=16, lanes=100),
          with_empty_slots(
              scene_factory.straight_road_scene(speed=3.0),
              agents=16,
              lanes=100,
          ),
      ]
  )
  trimmed = scene_batching.trim_padding(scenes, SHAPE.max_agents, 2)
  assert trimmed.agent_valid.shape[-1] == 3  # the 3 real tracks
  # 1 real lane: kept are as many as there are stop-line slots.
  assert trimmed.map.lane_valid.shape[-2] == reactive_agents.MAX_STOP_LINES
  p = params(max_steps=30, reactive=reactive)
  run = closed_loop.make_rollout_fn(_weaving_policy, p)
  padded, cut = run(scenes), run(trimmed)
  # Everything but the agent slots dropped (unchanged logs) is the same.
  kept = lambda x: x[..., :3] if x.ndim == 3 else x[:, :, :3]
  agents = padded.final.agents
  agents = agents.replace(
      progress=agents.progress[:, :3],
      speed=agents.speed[:, :3],
      xy=kept(agents.xy),
      yaw=kept(agents.yaw),
      velocity=kept(agents.velocity),
  )
  assert_same_bits(
      padded.replace(final=padded.final.replace(agents=agents)), cut
  )
  # `simulate` trims: its outcomes are those of the padded scenes.
  outcomes, _ = closed_loop.simulate(
      _weaving_policy, [(scenes, np.ones(2, bool))], p
  )
  assert outcomes == closed_loop.with_expert_distances(
      closed_loop.scene_outcomes(
          padded.final, scenes.scene_index, padded.scene_steps
      ),
      scenes.ego_xy,
      p.start_frame,
  )
