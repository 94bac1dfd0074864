r"""Closed-loop and influence throughput with a tiny planner (CPU or GPU).

  python -m benchmarks.bench_closed_loop                       # CPU defaults
  python -m benchmarks.bench_closed_loop --scenes 12 --frames 248 --width 16 \
      --agents 64 --agent-slots 512 --lanes 192 --lane-slots 768 \
      --max-agents 64 --max-lanes 96 --history 10 --reactive   # study-like
  python -m benchmarks.bench_closed_loop --scenes 32 --frames 248 --raster 224 \
      --width 32                                               # GPU-sized

Prints the planner's batched rate, simulated closed-loop steps/s with its share
of that rate, early exit against the full scan, and influence predictions/s;
what each figure counts is in `main`'s docstring.
"""

from __future__ import annotations

from absl import flags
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
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.train import sharding
from avplan_jax.train import state as state_lib
from benchmarks import flag_args
from benchmarks import goals
from benchmarks import timing
from configs import base as base_config


def random_scene(
    rng, index, frames, agents, lanes, lane_points=16
) -> structs.SceneLog:
  """A plausible unbatched scene (see the module docstring), no empty slots."""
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


def random_planner(
    raster_params, future_frames, width, seed=0, backbone="resnet_tiny"
):
  """(model, variables, policy): a randomly initialised planner (`backbone`
  of `width`, resnet_tiny by default) and its policy (rasterize + the model)."""
  model_config = base_config.get_config().model
  model = planner.Planner(
      backbone=resnet.backbone_from_name(backbone, width, model_config.dtype),
      future_frames=future_frames,
      trajectory=model_config.trajectory,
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
  return random_planner(raster_params, future_frames, width, seed)[2]


def pad_slots(scene: structs.SceneLog, agents: int, lanes: int):
  """`scene` with empty agent and lane slots appended up to `agents` tracks
  and `lanes` lane chunks (never fewer than it has)."""

  def pad(x, axis, size, value=0):
    x = np.asarray(x)
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, max(size - x.shape[axis], 0))
    return np.pad(x, widths, constant_values=value)

  return scene.replace(
      agent_xy=pad(scene.agent_xy, 1, agents),
      agent_yaw=pad(scene.agent_yaw, 1, agents),
      agent_extent=pad(scene.agent_extent, 1, agents),
      agent_velocity=pad(scene.agent_velocity, 1, agents),
      agent_label=pad(scene.agent_label, 1, agents),
      agent_label_prob=pad(scene.agent_label_prob, 1, agents),
      agent_track_id=pad(scene.agent_track_id, 0, agents, -1),
      agent_valid=pad(scene.agent_valid, 1, agents, False),
      map=scene.map.replace(
          lane_left=pad(scene.map.lane_left, 0, lanes),
          lane_right=pad(scene.map.lane_right, 0, lanes),
          lane_valid=pad(scene.map.lane_valid, 0, lanes, False),
          lane_state=pad(scene.map.lane_state, 0, lanes),
      ),
      lane_state=pad(scene.lane_state, 1, lanes),
  )


def simulated_steps(result: closed_loop.Rollout) -> int:
  """Steps of scenes still running, over the batch (what the loop delivers)."""
  return int(np.asarray(result.final.steps).sum())


def step_split(policy, forward, raster_params, scenes, params, runs):
  """{part: median (wall, CPU) seconds} of one closed-loop step of a scene
  batch (S, ...).

  The parts of `closed_loop.rollout_step`, each jitted on its own, timed on
  the first step's inputs and called in turn
  (`timing.interleaved_wall_and_cpu`): "build" (driven scenes -> samples),
  "rasterize",
  "model" (the forward pass on the rasters) and "advance" (collision and
  off-reference checks, agents, the new pose), and "whole step", the jitted
  `rollout_step` itself (XLA may fuse across the parts, so the parts need not
  add up to it exactly).
  """
  paths = jax.vmap(reactive_agents.logged_paths)(scenes)
  state = jax.vmap(closed_loop.initial_state, in_axes=(0, None, 0))(
      scenes, params.start_frame, paths
  )
  if params.reactive is None:
    paths = None

  @jax.jit
  def build(scenes, state):
    sample = lambda s, f, p: samples_lib.build_sample(
        s, f, p, params.sample_shape
    )
    return jax.vmap(sample)(
        jax.vmap(closed_loop.driven_scene)(scenes, state),
        state.frame,
        state.pose,
    )

  raster = jax.jit(lambda s: rasterize.rasterize_batch(s, raster_params))

  @jax.jit
  def advance(scenes, state, predicted, paths):
    return jax.vmap(closed_loop.advance, in_axes=(0, 0, 0, None, 0))(
        scenes, state, predicted, params, paths
    )

  whole = jax.jit(
      lambda scenes, state, paths: closed_loop.rollout_step(
          policy, scenes, state, params, paths
      )
  )
  samples = build(scenes, state)
  rasters = raster(samples)
  predicted = policy(samples)
  parts = {
      "build": lambda: build(scenes, state),
      "rasterize": lambda: raster(samples),
      "model": lambda: forward(rasters),
      "advance": lambda: advance(scenes, state, predicted, paths),
      "whole step": lambda: whole(scenes, state, paths),
  }
  spans = timing.interleaved_wall_and_cpu(parts, [()] * runs)
  return {name: np.median(times, axis=0) for name, times in spans.items()}


def same_bits(a, b) -> bool:
  """Whether two pytrees of arrays hold the same values bit for bit."""
  left, right = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
  return len(left) == len(right) and all(
      np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
      for x, y in zip(left, right)
  )


def share_of_policy(goal, work, count, policy, samples, runs, detail):
  """Prints `goal`'s line: `count` results of `work()` per second against
  `policy(samples)`'s samples per second, the two timed alternately
  (`timing.interleaved_wall_and_cpu`: a machine shared with other work slows
  both alike). The verdict is for wall time; the CPU-time share is in the line.
  """
  spans = timing.interleaved_wall_and_cpu(
      {"work": work, "policy": lambda: policy(samples)}, [()] * runs
  )
  work_s, policy_s = (np.median(spans[k], axis=0) for k in ("work", "policy"))
  size = samples.ego_pose.shape[0]
  share = 100 * (count / work_s) / (size / policy_s)  # (wall, CPU)
  print(
      goals.goal_line(
          goal,
          share[0],
          f"{detail}; {count / work_s[0]:.1f} against {size / policy_s[0]:.1f}"
          f" /s, timed alternately; CPU time: {share[1]:.0f} %",
      )
  )


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_integer("scenes", 4, "scenes in the batch")
  flags.DEFINE_integer("frames", 21, "frames per scene")
  flags.DEFINE_integer("agents", 64, "track slots with agents")
  flags.DEFINE_integer("agent-slots", 0, "track slots, padded (>= A)")
  flags.DEFINE_integer("max-agents", 32, "N per sample")
  flags.DEFINE_integer("lanes", 32, "lane chunks along the path")
  flags.DEFINE_integer("lane-slots", 0, "lane slots, padded")
  flags.DEFINE_integer("max-lanes", 16, "M per sample")
  flags.DEFINE_integer("history", 1, "H per sample")
  flags.DEFINE_integer("raster", 112, "raster W = H [px]")
  flags.DEFINE_float("pixel-size", 0.0, "[m]; 0: 112 m window")
  flags.DEFINE_integer("width", 8, "backbone width")
  flags.DEFINE_string(
      "model",
      "resnet_tiny",
      "backbone name (the cpu preset's planner: resnet18, --width 16)",
  )
  flags.DEFINE_bool("reactive", False, "reactive (IDM) agents")
  flags.DEFINE_bool("no-loop", False, "skip the per-scene loop")
  flags.DEFINE_integer("slots", 0, "queue slots; 0: half the scenes")
  flags.DEFINE_integer("influence-batch", 2, "samples of the influence call")
  flags.DEFINE_integer("runs", 3, "timed calls (median) per figure")


def main(args):
  """Runs the benchmark; the figures, in order:

  Prints, for one batch of `--scenes` scenes (log replay, or reactive agents
  with `--reactive`):
  * the planner's batched rate at the same batch: samples/s of the model alone on
    one step's rasters, and of the policy (rasterize + model) on one step's
    samples: every simulated step needs one of each, so these bound the loop;
  * one step's split: build samples, rasterize, model, advance (collision
    checks and the rest), each jitted and timed alone (`step_split`), with its
    share of their sum, and the jitted whole step against that sum;
  * closed loop, simulated steps per second: only steps of scenes still running
    count (`RolloutState.steps`), since a stopped scene's step is skipped or
    thrown away; with its share of either planner rate (issue 32's goal: >= 80 %
    of rasterize + model on the same batch). Rollouts are timed on the scenes as padded
    and with their empty slots trimmed (`scene_batching.trim_padding`, what
    `closed_loop.simulate` runs), and, on the padded scenes, as a per-scene loop;
  * a queue: the scenes on `--slots` slots batch by batch against one queue
    whose stopped slots take the next scene (`closed_loop.rollout_queue`), the
    time ratio, and whether they agree bit for bit;
  * early exit: the rollout (`closed_loop.rollout`, which stops once no scene
    runs) against `closed_loop.rollout_full_scan` (every one of `max_steps`)
    on the same scenes, their time ratio, and whether they agree bit for bit;
  * influence, masked predictions per second: `agent_influence` on a batch of
    `--influence-batch` samples, N + 1 predictions per sample (N slots masked one
    at a time, plus the unmasked plan), against rasterize + model on a batch of
    as many samples (issue 32's goal: >= 80 %).

  Scenes are random but plausible: the ego drives a gentle curve at ~10 m/s, 60 %
  of the first `--agents` track slots hold agents moving around it (some entering
  late), with `--lanes` lane chunks along the path; `--agent-slots` and
  `--lane-slots` pad them with empty slots as scene records do. Each figure is the
  median of `--runs` timed calls after a warm-up (compilation) call.
  """

  rng = np.random.default_rng(0)
  scenes = [
      pad_slots(
          random_scene(rng, i, args.frames, args.agents, args.lanes),
          args.agent_slots,
          args.lane_slots,
      )
      for i in range(args.scenes)
  ]
  shape = samples_lib.SampleShape(
      history_frames=args.history,
      future_frames=12,
      max_agents=args.max_agents,
      max_lanes=args.max_lanes,
      max_crosswalks=4,
  )
  raster_params = rasterize.RasterParams(
      raster_size=(args.raster, args.raster),
      pixel_size=args.pixel_size or 0.5 * 224 / args.raster,
  )
  model, variables, policy = random_planner(
      raster_params, shape.future_frames, args.width, backbone=args.model
  )
  params = closed_loop.ClosedLoopParams(
      sample_shape=shape,
      start_frame=0,
      max_steps=args.frames - 1,
      max_deviation_m=4.0,
      reactive=(
          reactive_agents.ReactiveParams.from_config(
              base_config.get_config().eval
          )
          if args.reactive
          else None
      ),
  )
  batch = scene_batching.stack_scenes(scenes)
  trimmed = scene_batching.trim_padding(
      batch, shape.max_agents, shape.max_lanes
  )
  print(
      f"jax {jax.__version__} on {jax.devices()[0].device_kind}: {args.scenes} "
      f"scenes x {params.max_steps} steps, "
      f"{'reactive' if args.reactive else 'log-replay'} agents, tracks "
      f"{args.agents} of {batch.agent_valid.shape[-1]} slots (trimmed to "
      f"{trimmed.agent_valid.shape[-1]}), lanes {args.lanes} of "
      f"{batch.map.lane_valid.shape[-2]} (trimmed to "
      f"{trimmed.map.lane_valid.shape[-2]}), N={args.max_agents}, "
      f"M={args.max_lanes}, H={args.history}, raster {args.raster}^2 x "
      f"{rasterize.num_channels(raster_params)}, {args.model} width "
      f"{args.width}; median of {args.runs}"
  )
  batch, trimmed = jax.device_put(batch), jax.device_put(trimmed)

  # The planner alone at the same batch, on the samples of the first step.
  state = jax.vmap(closed_loop.initial_state, in_axes=(0, None))(batch, 0)
  samples = jax.jit(
      jax.vmap(lambda s, f, p: samples_lib.build_sample(s, f, p, shape))
  )(batch, state.frame, state.pose)
  rasters = jax.jit(lambda s: rasterize.rasterize_batch(s, raster_params))(
      samples
  )
  forward = jax.jit(lambda r: model.apply(variables, r, train=False))
  jitted_policy = jax.jit(policy)

  def planner_rates(size):
    """(model, rasterize + model) samples/s at batch `size` (<= scenes)."""
    model_rate = size / timing.median_seconds(
        forward, rasters[:size], runs=args.runs
    )
    policy_rate = size / timing.median_seconds(
        jitted_policy,
        jax.tree.map(lambda x: x[:size], samples),
        runs=args.runs,
    )
    print(
        f"planner, batch {size}: model {model_rate:9.1f} samples/s, "
        f"rasterize + model {policy_rate:9.1f} samples/s"
    )
    return model_rate, policy_rate

  rates = planner_rates(args.scenes)

  split = step_split(
      policy, forward, raster_params, trimmed, params, 5 * args.runs
  )
  parts = sum(v for k, v in split.items() if k != "whole step")
  for clock, i in (("wall", 0), ("CPU", 1)):
    print(
        f"one step of the trimmed batch ({clock}), "
        + ", ".join(
            f"{k} {v[i] * 1e3:.2f} ms ({v[i] / parts[i]:.0%})"
            for k, v in split.items()
            if k != "whole step"
        )
        + f"; whole step {split['whole step'][i] * 1e3:.2f} ms "
        f"({split['whole step'][i] / parts[i]:.0%} of the parts' sum)"
    )

  run = closed_loop.make_rollout_fn(policy, params)
  result = run(batch)
  steps = simulated_steps(result)
  print(
      f"simulated steps {steps} of {args.scenes * params.max_steps} "
      f"({steps / (args.scenes * params.max_steps):.0%}): stop reasons "
      f"{np.bincount(np.asarray(result.final.reason), minlength=4)[1:]} "
      "(end, collision, off reference)"
  )

  def report(name, seconds, planner=rates):
    """Prints steps/s against the planner's (model, policy) rates."""
    rate = steps / seconds
    print(
        f"closed loop, {name:<26} {rate:9.1f} steps/s ({seconds:.3f} s), "
        f"{rate / planner[0]:4.0%} of the model's rate, "
        f"{rate / planner[1]:4.0%} of rasterize + model"
    )
    return seconds

  padded = report(
      "vmapped, padded:", timing.median_seconds(run, batch, runs=args.runs)
  )
  cut = report(
      "vmapped, trimmed:",
      timing.median_seconds(run, trimmed, runs=args.runs),
  )
  share_of_policy(
      goals.CLOSED_LOOP_SHARE,
      lambda: run(trimmed),
      steps,
      jitted_policy,
      samples,
      args.runs,
      f"vmapped, trimmed, batch {args.scenes}",
  )
  print(
      f"trimming empty slots: {padded / cut:.2f}x faster, same bits: "
      f"{same_bits(result.final.reason, run(trimmed).final.reason)}"
      " (stop reasons; tests pin the rest)"
  )
  if jax.device_count() > 1 and args.scenes % jax.device_count() == 0:
    # XLA_FLAGS=--xla_force_host_platform_device_count=N on a CPU.
    split = closed_loop.make_rollout_fn(policy, params, sharding.data_mesh())
    seconds = report(
        f"split over {jax.device_count()} devices:",
        timing.median_seconds(split, trimmed, runs=args.runs),
    )
    print(
        f"splitting the trimmed batch over the devices: {cut / seconds:.2f}x "
        f"faster, same bits: {same_bits(run(trimmed), split(trimmed))}"
    )
  # The same scenes on `--slots` slots: batch by batch, and as one queue
  # whose stopped slots take the next scene (what `closed_loop.simulate` does).
  slots = args.slots or max(args.scenes // 2, 1)
  if args.scenes % slots == 0 and slots < args.scenes:
    # Rolled out `slots` at a time: compared with the planner at that batch.
    slot_rates = planner_rates(slots)
    by_batch = closed_loop.make_rollout_fn(policy, params)
    parts = [
        jax.tree.map(lambda x, i=i: x[i : i + slots], trimmed)
        for i in range(0, args.scenes, slots)
    ]

    def batch_by_batch(*batches):
      return [by_batch(b) for b in batches]

    plain = report(
        f"{slots} slots, batch by batch:",
        timing.median_seconds(batch_by_batch, *parts, runs=args.runs),
        slot_rates,
    )
    queued = closed_loop.make_rollout_fn(policy, params, slots=slots)
    valid = np.ones(args.scenes, bool)
    seconds = report(
        f"{slots} slots, one queue:",
        timing.median_seconds(queued, trimmed, valid, runs=args.runs),
        slot_rates,
    )
    share_of_policy(
        goals.CLOSED_LOOP_SHARE,
        lambda: queued(trimmed, valid),
        steps,
        jitted_policy,
        jax.tree.map(lambda x: x[:slots], samples),
        args.runs,
        f"one queue on {slots} slots (what closed_loop.simulate runs)",
    )
    expected = jax.tree.map(
        lambda *x: np.concatenate(x), *batch_by_batch(*parts)
    )
    print(
        f"refilling stopped slots from the queue: {plain / seconds:.2f}x "
        f"faster, same bits: {same_bits(expected, queued(trimmed, valid))}"
    )
  full_scan = jax.jit(
      lambda s: closed_loop.rollout_full_scan(policy, s, params)
  )
  full = timing.median_seconds(full_scan, batch, runs=args.runs)
  print(
      f"early exit vs full scan of {params.max_steps} steps (padded): "
      f"{full / padded:.2f}x faster ({full:.3f} s), same bits: "
      f"{same_bits(result, full_scan(batch))}"
  )
  if not args.no_loop:
    singles = [jax.device_put(scene_batching.stack_scenes([s])) for s in scenes]

    def loop(*one_scene_batches):
      return [run(b) for b in one_scene_batches]

    report(
        "per-scene loop, padded:",
        timing.median_seconds(loop, *singles, runs=args.runs),
    )

  frames = jnp.arange(args.influence_batch) + args.frames // 2
  infl_samples = samples_lib.samples_at_frames(scenes[0], frames, shape)
  influence_fn = jax.jit(lambda s: influence.agent_influence(policy, s))
  seconds = timing.median_seconds(influence_fn, infl_samples, runs=args.runs)
  predictions = args.influence_batch * (args.max_agents + 1)
  # What the predictions must cost: rasterize + model on as many samples.
  copies = jax.tree.map(
      lambda x: jnp.repeat(x, args.max_agents + 1, axis=0), infl_samples
  )
  print(
      f"influence, batch {args.influence_batch} x {args.max_agents + 1} "
      f"predictions: {predictions / seconds:9.1f} masked predictions/s "
      f"({seconds:.3f} s)"
  )
  share_of_policy(
      goals.INFLUENCE_SHARE,
      lambda: influence_fn(infl_samples),
      predictions,
      jitted_policy,
      copies,
      args.runs,
      f"batch {args.influence_batch} x {args.max_agents + 1}, against "
      f"rasterize + model on {predictions} samples",
  )


if __name__ == "__main__":
  flag_args.run(define_flags, main)
