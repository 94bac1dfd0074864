"""Reactive agents and traffic lights: stop lines on hand-made maps."""

import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.data import samples as samples_lib
from avplan_jax.data import structs
from avplan_jax.evaluation import closed_loop
from avplan_jax.evaluation import policies
from avplan_jax.evaluation import reactive_agents
from avplan_jax.evaluation import scene_batching
from avplan_jax.testing import scene_factory
from configs import base

SHAPE = samples_lib.SampleShape(
    history_frames=1,
    future_frames=12,
    max_agents=3,
    max_lanes=2,
    max_crosswalks=1,
)
REACTIVE = reactive_agents.ReactiveParams.from_config(base.get_config().eval)
NUM_FRAMES = 80
STOP_LINE_X = 20.0
RED_FROM = 40  # the light turns red at this frame
EGO_LEAVES = 10  # the ego blocks the lane until this frame, then moves aside
LIGHT = structs.LaneLightState


def params(reactive=REACTIVE):
  # Moving aside takes the ego off the expert path: no off-reference stop.
  return closed_loop.ClosedLoopParams(
      sample_shape=SHAPE,
      start_frame=0,
      max_steps=NUM_FRAMES - 1,
      max_deviation_m=1e3,
      reactive=reactive,
  )


def run(policy, scenes, p):
  return closed_loop.make_rollout_fn(policy, p)(
      scene_batching.stack_scenes(scenes)
  )


def light_scene(red_from=RED_FROM, agent_speed=10.0):
  """A lane along +x in two chunks, x in [-30, -5] and [-5, 20], controlled by
  a light green until `red_from`, red after; its stop line is at x = 20.

  The expert drives away at 20 m/s from x = 0. Agent 0 drives the lane from
  x = -15 at `agent_speed` (at 10 m/s its front crosses the line at frame 33,
  on green); agents 1 and 2 are parked far away.
  """
  scene = scene_factory.straight_road_scene(num_frames=NUM_FRAMES, speed=20.0)
  road = scene.map
  left, right = np.array(road.lane_left), np.array(road.lane_right)
  for chunk, (x0, x1) in enumerate([(-30.0, -5.0), (-5.0, STOP_LINE_X)]):
    xs = np.linspace(x0, x1, left.shape[1], dtype=np.float32)
    left[chunk] = np.stack([xs, np.full_like(xs, 1.75)], -1)
    right[chunk] = np.stack([xs, np.full_like(xs, -1.75)], -1)
  valid = np.array(road.lane_valid)
  valid[:2] = True
  lane_state = np.zeros_like(scene.lane_state)
  lane_state[:, :2] = LIGHT.GREEN
  lane_state[red_from:, :2] = LIGHT.RED
  agent_xy = np.array(scene.agent_xy)
  agent_xy[:, 0, 0] = -15.0 + agent_speed * np.arange(NUM_FRAMES) / 10.0
  agent_xy[:, 0, 1] = 0.0
  agent_xy[:, 1:] = (0.0, 200.0)
  velocity = np.array(scene.agent_velocity)
  velocity[:, 0] = (agent_speed, 0.0)
  velocity[:, 1:] = 0.0
  return scene.replace(
      map=road.replace(lane_left=left, lane_right=right, lane_valid=valid),
      lane_state=lane_state,
      agent_xy=agent_xy,
      agent_velocity=velocity,
  )


def blocking_then_aside_policy(samples):
  """Stands still until `EGO_LEAVES`, then steps 6 m to its left and stays."""
  future = samples.ego_future_yaw.shape[-1]
  aside = jnp.where(samples.frame_index == EGO_LEAVES, 6.0, 0.0)  # (B,)
  poses = jnp.zeros(
      samples.ego_future_yaw.shape[:-1] + (future, 3), jnp.float32
  )
  return poses.at[:, :, 1].set(aside[:, None])


def final_agents(result, i=0):
  return jax.tree.map(lambda x: np.asarray(x[i]), result.final.agents)


def test_held_back_agent_stops_at_the_red_light_its_log_crossed_on_green():
  red, green = light_scene(), light_scene(red_from=10_000)
  # In the log agent 0's front crosses the line (x = 20) at frame 33, on green.
  logged_front = red.agent_xy[:, 0, 0] + 2.25
  assert logged_front[32] < STOP_LINE_X < logged_front[33]
  result = run(blocking_then_aside_policy, [red, green], params())
  assert (np.asarray(result.final.reason) == closed_loop.StopReason.END).all()
  stopped, crossed = final_agents(result, 0), final_agents(result, 1)
  # Held back by the ego until frame 10, both are at x = 6.22 at frame 39 (on
  # the same path, behind their log); then only the light differs.
  np.testing.assert_array_equal(stopped.xy[:RED_FROM], crossed.xy[:RED_FROM])
  assert stopped.xy[RED_FROM - 1, 0, 0] + 2.25 < logged_front[RED_FROM - 1] - 10
  front = stopped.xy[:, 0, 0] + 2.25
  # It brakes for the red line and comes to rest IDM's s0 = 2 m before it
  # (18.01 m), never moving backwards.
  assert np.all(np.diff(front) >= 0)
  assert STOP_LINE_X - REACTIVE.min_gap_m - 0.1 < front[-1] < STOP_LINE_X
  assert stopped.speed[0] < 0.1
  # With the light green it drives on over the line, catching up with its log.
  assert crossed.xy[-1, 0, 0] + 2.25 > STOP_LINE_X + 30
  # The parked agents are their logs.
  np.testing.assert_array_equal(stopped.xy[:, 1:], red.agent_xy[:, 1:])


def test_lights_off_the_red_light_is_ignored():
  result = run(
      blocking_then_aside_policy,
      [light_scene(), light_scene(red_from=10_000)],
      params(REACTIVE._replace(stop_at_lights=False)),
  )
  np.testing.assert_array_equal(
      final_agents(result, 0).xy, final_agents(result, 1).xy
  )


def test_agent_on_schedule_follows_its_log_through_green_and_red():
  # The expert drives away ahead of agent 0: nothing holds it back, so it is on
  # schedule; a light says nothing its log did not already obey (green), and a
  # log that crosses on red (red from frame 0) is kept, by the logged-gap cap.
  scenes = [light_scene(red_from=10_000), light_scene(red_from=0)]
  result = run(policies.expert_replay_policy, scenes, params())
  for i, scene in enumerate(scenes):
    agents = final_agents(result, i)
    assert result.final.reason[i] == closed_loop.StopReason.END
    np.testing.assert_array_equal(agents.xy, scene.agent_xy)
    np.testing.assert_array_equal(agents.yaw, scene.agent_yaw)
    np.testing.assert_array_equal(agents.velocity, scene.agent_velocity)


def chunk_map(states):
  """Chunks along +x, 10 m each and 3.5 m wide: chunk k over [10k, 10k + 10]
  (consecutive chunks continue each other); `states` (K,) their light states."""
  road = scene_factory.empty_map(num_lanes=len(states) + 1, lane_points=4)
  left, right = np.array(road.lane_left), np.array(road.lane_right)
  for k in range(len(states)):
    xs = np.linspace(10.0 * k, 10.0 * k + 10.0, 4, dtype=np.float32)
    left[k] = np.stack([xs, np.full_like(xs, 1.75)], -1)
    right[k] = np.stack([xs, np.full_like(xs, -1.75)], -1)
  valid = np.array(road.lane_valid)
  valid[: len(states)] = True
  road = road.replace(lane_left=left, lane_right=right, lane_valid=valid)
  return road, np.array(list(states) + [LIGHT.NO_LIGHT], np.int32)


def test_stop_lines_end_the_controlled_stretch_of_a_lane():
  # red, red (one lane), then an uncontrolled chunk (a junction connector),
  # then green, then yellow (another lane), then padding.
  road, state = chunk_map(
      [LIGHT.RED, LIGHT.RED, LIGHT.NO_LIGHT, LIGHT.GREEN, LIGHT.YELLOW]
  )
  lines = jax.jit(reactive_agents.stop_lines)(road, state[None])
  # Chunk 0 is continued by the controlled chunk 1 and chunk 3 by chunk 4; the
  # uncontrolled chunk 2 after chunk 1 does not continue a controlled stretch.
  np.testing.assert_array_equal(lines.chunk[:2], [1, 4])
  np.testing.assert_array_equal(lines.valid, [True, True] + [False] * 4)
  assert lines.dropped == 0
  np.testing.assert_allclose(
      lines.xy[:2], [(20.0, 0.0), (50.0, 0.0)], atol=1e-5
  )
  np.testing.assert_allclose(lines.yaw[:2], 0.0, atol=1e-6)
  np.testing.assert_allclose(lines.half_width[:2], 1.75, atol=1e-6)
  # Both say stop now (red, yellow); green would not.
  stopping = reactive_agents.stopping_lines(lines, state)
  np.testing.assert_array_equal(stopping, [True, True] + [False] * 4)
  state[4] = LIGHT.GREEN
  assert not reactive_agents.stopping_lines(lines, state)[1]


def test_gap_to_stop_line_binds_agents_that_can_stop_before_it():
  road, state = chunk_map([LIGHT.RED])
  lines = reactive_agents.stop_lines(road, state[None])
  stopping = reactive_agents.stopping_lines(lines, state)
  # Fronts (+2 m) 8 m before the line at x = 10, unless said otherwise.
  pose = np.array(
      [
          (0.0, 0.0, 0.0),  # 5 m/s: stops in 4.2 m < 8 m
          (0.0, 0.0, 0.0),  # 7.5 m/s: needs 9.4 m > 8 m, too close: drives on
          (11.0, 0.0, 0.0),  # past the line
          (0.0, 3.5, 0.0),  # in the next lane
          (20.0, 0.0, np.pi),  # driving the other way (the line is ahead)
          (0.0, 0.0, 0.0),  # a pedestrian
          (0.0, 1.0, -0.1),  # off-centre in the lane, turned back to it
      ],
      np.float32,
  )
  extent = np.full((7, 2), (4.0, 1.8), np.float32)
  speed = np.array([5.0, 7.5, 5.0, 5.0, 5.0, 5.0, 5.0], np.float32)
  obeys = np.array([True] * 5 + [False, True])
  gap = jax.jit(reactive_agents.gap_to_stop_line, static_argnames="params")(
      pose, extent, speed, obeys, lines, stopping, params=REACTIVE
  )
  x_local = 10.0 * np.cos(0.1) + 1.0 * np.sin(0.1)  # 10.05 m ahead
  np.testing.assert_allclose(
      gap,
      [8.0, np.inf, np.inf, np.inf, np.inf, np.inf, x_local - 2.0],
      rtol=1e-6,
  )


def test_vmapped_rollout_with_lights_equals_per_scene_loop():
  scenes = [
      light_scene(),
      light_scene(red_from=10_000),
      light_scene(red_from=45, agent_speed=8.0),
  ]
  p = params()
  batched = run(blocking_then_aside_policy, scenes, p)

  @jax.jit
  def one_step(scene, state):
    sample = samples_lib.build_sample(
        closed_loop.driven_scene(scene, state), state.frame, state.pose, SHAPE
    )
    predicted = blocking_then_aside_policy(
        jax.tree.map(lambda x: x[None], sample)
    )[0]
    return closed_loop.advance(scene, state, predicted, p)

  for i, scene in enumerate(scenes):
    state = closed_loop.initial_state(scene, 0)
    for _ in range(p.max_steps):
      state = one_step(scene, state)
    state = closed_loop.finish(state)
    for name in ("reason", "steps", "frame"):
      assert getattr(state, name) == getattr(batched.final, name)[i], name
    np.testing.assert_allclose(
        state.agents.xy, batched.final.agents.xy[i], atol=1e-4
    )
    np.testing.assert_allclose(
        state.agents.speed, batched.final.agents.speed[i], atol=1e-4
    )
  # Stopped at the line; over it on green; and over it on red: at frame 45,
  # when it turns, the third is 5 m before the line at 9.7 m/s and would need
  # 15.6 m at b = 3 m/s^2, too close to stop comfortably, so it drives on.
  front = np.asarray(batched.final.agents.xy[:, -1, 0, 0]) + 2.25
  assert front[0] < STOP_LINE_X < front[1] and front[2] > STOP_LINE_X + 10
  x = np.asarray(batched.final.agents.xy[2, :, 0, 0])
  speed = (x[45] - x[44]) * 10.0
  assert (
      0.0
      < STOP_LINE_X - (x[45] + 2.25)
      < speed**2 / (2 * REACTIVE.comfortable_brake_mps2)
  )
