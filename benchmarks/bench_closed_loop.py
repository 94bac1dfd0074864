r"""Closed-loop and influence throughput with a tiny planner (CPU or GPU).

  python -m benchmarks.bench_closed_loop                       # CPU defaults
  python -m benchmarks.bench_closed_loop --scenes 32 --frames 248 --raster 224 \
      --width 32                                               # GPU-sized

Prints:
* closed loop, simulated steps per second (sample build + raster + planner +
  collision and off-reference checks), for one vmapped `lax.scan` rollout of
  `--scenes` scenes, and for a per-scene loop of the same jitted rollout on one
  scene at a time;
* influence, masked predictions per second: `agent_influence` on a batch of
  `--influence-batch` samples, N + 1 predictions per sample (N slots masked one
  at a time, plus the unmasked plan).

Scenes are random but plausible: the ego drives a gentle curve at ~10 m/s, 60 %
of the `--agents` track slots hold agents moving around it (some entering late),
with lane chunks along the path. Each figure is the median of `--runs` timed calls
after a warm-up (compilation) call.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.data import samples as samples_lib
from avplan_jax.data import structs
from avplan_jax.evaluation import closed_loop
from avplan_jax.evaluation import influence
from avplan_jax.evaluation import policies
from avplan_jax.evaluation import reactive_agents
from avplan_jax.evaluation import scene_batching
from avplan_jax.model import planner
from avplan_jax.model import resnet
from avplan_jax.pipeline import rasterize
from avplan_jax.train import state as state_lib
from benchmarks import timing


def random_scene(
    rng, index, frames, agents, lanes, lane_points=16
) -> structs.SceneLog:
  """A plausible unbatched scene (see the module docstring)."""
  t = np.arange(frames) / structs.FRAME_RATE_HZ
  curvature = rng.uniform(-0.01, 0.01)
  yaw = curvature * 10.0 * t
  ego_xy = np.cumsum(np.stack([np.cos(yaw), np.sin(yaw)], -1), 0) - [1.0, 0.0]
  real = rng.random(agents) < 0.6
  start = ego_xy[rng.integers(0, frames, agents)] + rng.normal(
      0, 15, (agents, 2)
  )
  heading = rng.uniform(-np.pi, np.pi, agents)
  speed = rng.uniform(0, 10, agents)
  velocity = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
  agent_xy = start[None] + t[:, None, None] * velocity[None]
  appear = rng.integers(0, frames // 2, agents)
  agent_valid = real[None] & (np.arange(frames)[:, None] >= appear[None])
  # Keep agents off the ego's own box so the expert would not collide.
  agent_valid &= np.linalg.norm(agent_xy - ego_xy[:, None], axis=-1) > 6.0
  chunk = np.linspace(0, frames - 1, lanes * lane_points).astype(int)
  centre = ego_xy[chunk].reshape(lanes, lane_points, 2)
  normal = (
      np.stack([-np.sin(yaw[chunk]), np.cos(yaw[chunk])], -1).reshape(
          lanes, lane_points, 2
      )
      * 1.75
  )
  mask = lambda a, v: np.where(v[..., None], a, 0.0).astype(np.float32)
  return structs.SceneLog(
      scene_index=np.int32(index),
      origin=np.zeros(2),
      num_frames=np.int32(frames),
      ego_xy=ego_xy.astype(np.float32),
      ego_yaw=yaw.astype(np.float32),
      agent_xy=mask(agent_xy, agent_valid),
      agent_yaw=np.where(agent_valid, heading[None], 0).astype(np.float32),
      agent_extent=mask(
          np.broadcast_to([4.5, 1.9], (frames, agents, 2)), agent_valid
      ),
      agent_velocity=mask(
          np.broadcast_to(velocity, (frames, agents, 2)), agent_valid
      ),
      agent_label=np.where(
          agent_valid, structs.L5_LABEL_INDEX["CAR"], 0
      ).astype(np.int32),
      agent_label_prob=agent_valid.astype(np.float32),
      agent_track_id=np.where(real, np.arange(agents), -1).astype(np.int32),
      agent_valid=agent_valid,
      map=structs.MapPolylines(
          lane_left=(centre + normal).astype(np.float32),
          lane_right=(centre - normal).astype(np.float32),
          lane_valid=np.ones((lanes, lane_points), bool),
          lane_state=np.zeros(lanes, np.int32),
          crosswalk=np.zeros((4, 8, 2), np.float32),
          crosswalk_valid=np.zeros((4, 8), bool),
      ),
      lane_state=np.zeros((frames, lanes), np.int32),
  )


def tiny_planner(raster_params, future_frames, width, seed=0):
  """(model, variables, policy): a randomly initialised resnet_tiny planner and
  its policy (rasterize + the model)."""
  model = planner.Planner(
      backbone=resnet.backbone_from_name("resnet_tiny", width),
      future_frames=future_frames,
  )
  w, h = raster_params.raster_size
  shape = (1, h, w, rasterize.num_channels(raster_params))
  variables = state_lib.init_variables(model, jax.random.key(seed), shape)
  return (
      model,
      variables,
      policies.make_model_policy(model.apply, variables, raster_params),
  )


def tiny_policy(raster_params, future_frames, width, seed=0):
  """Rasterize + a randomly initialised resnet_tiny planner."""
  return tiny_planner(raster_params, future_frames, width, seed)[2]


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--scenes", type=int, default=4)
  parser.add_argument("--frames", type=int, default=21)
  parser.add_argument(
      "--agents", type=int, default=64, help="track slots per scene"
  )
  parser.add_argument("--max-agents", type=int, default=32, help="N per sample")
  parser.add_argument("--lanes", type=int, default=32)
  parser.add_argument(
      "--raster", type=int, default=112, help="raster W = H [px]"
  )
  parser.add_argument("--width", type=int, default=8, help="resnet_tiny width")
  parser.add_argument("--influence-batch", type=int, default=2)
  parser.add_argument("--runs", type=int, default=3)
  args = parser.parse_args()

  rng = np.random.default_rng(0)
  scenes = [
      random_scene(rng, i, args.frames, args.agents, args.lanes)
      for i in range(args.scenes)
  ]
  shape = samples_lib.SampleShape(
      history_frames=1,
      future_frames=12,
      max_agents=args.max_agents,
      max_lanes=16,
      max_crosswalks=4,
  )
  raster_params = rasterize.RasterParams(
      raster_size=(args.raster, args.raster), pixel_size=0.5 * 224 / args.raster
  )
  policy = tiny_policy(raster_params, shape.future_frames, args.width)
  params = closed_loop.ClosedLoopParams(
      sample_shape=shape,
      start_frame=0,
      max_steps=args.frames - 1,
      max_deviation_m=4.0,
  )
  print(
      f"jax {jax.__version__} on {jax.devices()[0].device_kind}: {args.scenes} "
      f"scenes x {args.frames - 1} steps, {args.agents} tracks, N="
      f"{args.max_agents}, raster {args.raster}^2 x "
      f"{rasterize.num_channels(raster_params)}, resnet_tiny width {args.width}; "
      f"median of {args.runs}"
  )

  run = closed_loop.make_rollout_fn(policy, params)
  batch = jax.device_put(scene_batching.stack_scenes(scenes))
  steps = args.scenes * params.max_steps
  vmapped = timing.median_seconds(run, batch, runs=args.runs)
  print(
      f"closed loop, vmapped over {args.scenes} scenes: "
      f"{steps / vmapped:9.1f} steps/s ({vmapped:.3f} s)"
  )
  reactive_run = closed_loop.make_rollout_fn(
      policy, params._replace(reactive=reactive_agents.ReactiveParams())
  )
  reactive = timing.median_seconds(reactive_run, batch, runs=args.runs)
  print(
      f"closed loop, vmapped, reactive agents:  "
      f"{steps / reactive:9.1f} steps/s ({reactive:.3f} s)"
  )
  singles = [jax.device_put(scene_batching.stack_scenes([s])) for s in scenes]

  def loop(*one_scene_batches):
    return [run(b) for b in one_scene_batches]

  looped = timing.median_seconds(loop, *singles, runs=args.runs)
  print(
      f"closed loop, per-scene loop:           "
      f"{steps / looped:9.1f} steps/s ({looped:.3f} s)"
  )

  frames = jnp.arange(args.influence_batch) + args.frames // 2
  samples = samples_lib.samples_at_frames(scenes[0], frames, shape)
  influence_fn = jax.jit(lambda s: influence.agent_influence(policy, s))
  seconds = timing.median_seconds(influence_fn, samples, runs=args.runs)
  predictions = args.influence_batch * (args.max_agents + 1)
  print(
      f"influence, batch {args.influence_batch} x {args.max_agents + 1} "
      f"predictions: {predictions / seconds:9.1f} masked predictions/s "
      f"({seconds:.3f} s)"
  )


if __name__ == "__main__":
  main()
