r"""Degradation and perturbation throughput: samples per second at batch 64.

  python -m benchmarks.bench_degrade_perturb            # CPU (all cores)
  taskset -c 0 python -m benchmarks.bench_degrade_perturb   # one core

Samples have the base config's sizes (10 history frames, 12 future, 64 agent
slots, 96 lane chunks of 16 points, 16 crosswalks): the ego drives a gentle curve
at 5-12 m/s and ~70 % of the agent observations are valid. Each figure is the
median of `--runs` calls after a compiling warm-up, the variants called in turn
(`timing.interleaved_wall_and_cpu`), in wall and CPU (all threads) seconds;
each is jitted and vmapped over the batch as the training step does it:

* degrade: range 40 m, FoV 270 deg, IoU 0.5, rotation noise 30 deg;
* perturb: p = 1 (the fit runs for every sample; p only selects afterwards),
  once per rejoin solver (`perturb.SOLVERS`), with the ratio to the default;
* both, chained in one jit (the base config's solver, `perturb.DEFAULT_SOLVER`);
* perturb at p = 0.5 (the training default, default solver), fitting every
  sample against skipping the chunks with no perturbed sample (`perturb.perturb_batch`), on
  max(8, `--runs`) keys (what the skip saves depends on how many they perturb).
"""

from __future__ import annotations

import functools
import math

from absl import flags
import jax
import numpy as np

from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import degrade
from avplan_jax.pipeline.perturb import perturb
from benchmarks import flag_args
from benchmarks import goals
from benchmarks import timing


def _arc(distance, curvature):
  """(..., 2) points, (...) headings at `distance` along a circle from the origin."""
  chord = distance * np.sinc(curvature * distance / (2 * np.pi))
  turn = curvature * distance
  return (
      np.stack([chord * np.cos(turn / 2), chord * np.sin(turn / 2)], -1),
      turn,
  )


def make_batch(
    batch,
    seed=0,
    history=10,
    future=12,
    agents=64,
    lanes=96,
    lane_points=16,
    crosswalks=16,
    crosswalk_points=16,
):
  """A realistic `Sample` batch with leading dim `batch` (see module docstring)."""
  rng = np.random.default_rng(seed)
  f32 = lambda x: np.asarray(x, np.float32)
  speed = rng.uniform(5, 12, (batch, 1))
  curvature = rng.uniform(-0.03, 0.03, (batch, 1))
  hist_xy, hist_yaw = _arc(-speed * 0.1 * np.arange(history + 1), curvature)
  fut_xy, fut_yaw = _arc(speed * 0.1 * np.arange(1, future + 1), curvature)
  agent_valid = rng.random((batch, agents, history + 1)) < 0.7
  seen = agent_valid.any(-1)
  future_valid = (rng.random((batch, agents, future)) < 0.7) & seen[..., None]
  start = rng.uniform(-60, 60, (batch, agents, 1, 2))
  velocity = rng.normal(0, 5, (batch, agents, 1, 2))
  agent_xy = start - velocity * 0.1 * np.arange(history + 1)[:, None]
  agent_future_xy = start + velocity * 0.1 * np.arange(1, future + 1)[:, None]
  heading = np.arctan2(velocity[..., 1], velocity[..., 0])
  lane_valid = np.ones((batch, lanes, lane_points), bool)
  lane_xy = rng.uniform(-60, 60, (batch, lanes, lane_points, 2))
  cw_valid = np.arange(crosswalk_points) < 4
  cw_valid = np.broadcast_to(cw_valid, (batch, crosswalks, crosswalk_points))
  mask = lambda a, v: np.where(
      v.reshape(v.shape + (1,) * (a.ndim - v.ndim)), a, 0
  )
  return structs.Sample(
      scene_index=np.arange(batch, dtype=np.int32),
      frame_index=np.full((batch,), 50, np.int32),
      ego_pose=f32(rng.uniform(-500, 500, (batch, 3))),
      ego_extent=f32(
          np.broadcast_to(
              [structs.EGO_LENGTH_M, structs.EGO_WIDTH_M], (batch, 2)
          )
      ),
      ego_history_xy=f32(hist_xy),
      ego_history_yaw=f32(hist_yaw),
      ego_history_valid=np.ones((batch, history + 1), bool),
      ego_future_xy=f32(fut_xy),
      ego_future_yaw=f32(fut_yaw),
      ego_future_valid=np.ones((batch, future), bool),
      agent_xy=f32(mask(agent_xy, agent_valid)),
      agent_yaw=f32(
          mask(np.broadcast_to(heading, agent_valid.shape), agent_valid)
      ),
      agent_extent=f32(
          mask(np.broadcast_to([4.5, 1.9], (batch, agents, 2)), seen)
      ),
      agent_velocity=f32(mask(velocity[:, :, 0], seen)),
      agent_label=np.where(seen, structs.L5_LABEL_INDEX["CAR"], 0).astype(
          np.int32
      ),
      agent_track_id=np.where(seen, np.arange(agents), -1).astype(np.int32),
      agent_valid=agent_valid,
      agent_future_xy=f32(mask(agent_future_xy, future_valid)),
      agent_future_yaw=f32(
          mask(np.broadcast_to(heading, future_valid.shape), future_valid)
      ),
      agent_future_valid=future_valid,
      map=structs.MapPolylines(
          lane_left=f32(lane_xy),
          lane_right=f32(lane_xy + [0.0, 3.5]),
          lane_valid=lane_valid,
          lane_state=np.zeros((batch, lanes), np.int32),
          crosswalk=f32(
              mask(
                  rng.uniform(
                      -40, 40, (batch, crosswalks, crosswalk_points, 2)
                  ),
                  cw_valid,
              )
          ),
          crosswalk_valid=cw_valid,
      ),
  )


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_integer("batch", 64, "samples per batch")
  flags.DEFINE_integer("runs", 5, "timed calls (median) per figure")


def main(args):
  batch = jax.device_put(make_batch(args.batch))
  key = jax.random.key(0)
  degrade_params = degrade.DegradeParams(
      range_m=40.0, fov_deg=270.0, iou=0.5, rotation_noise_rad=math.radians(30)
  )
  perturb_params = perturb.PerturbParams(probability=1.0)

  @jax.jit
  def degrade_batch(samples, key):
    del key
    return jax.vmap(degrade.degrade_sample, in_axes=(0, None, None))(
        samples, degrade_params, 0
    )

  def perturb_with(solver):
    @jax.jit
    def perturb_batch(samples, key):
      keys = jax.random.split(key, args.batch)
      return jax.vmap(
          functools.partial(perturb.perturb_sample, solver=solver),
          in_axes=(0, None, 0),
      )(samples, perturb_params, keys)

    return perturb_batch

  perturb_default = perturb_with(perturb.DEFAULT_SOLVER)

  @jax.jit
  def both(samples, key):
    return perturb_default(degrade_batch(samples, key), key)

  print(
      f"{jax.devices()[0].platform}, batch {args.batch}, "
      f"median of {args.runs} runs"
  )
  fns = {
      "degrade": degrade_batch,
      **{
          f"perturb {solver}": perturb_with(solver)
          for solver in perturb.SOLVERS
      },
      "degrade+perturb": both,
  }
  spans = timing.interleaved_wall_and_cpu(fns, [(batch, key)] * args.runs)
  timings = {name: np.median(runs, axis=0) for name, runs in spans.items()}
  for name, (wall, cpu) in timings.items():
    print(
        f"{name:>22}: {args.batch / wall:9.0f} samples/s "
        f"({wall * 1e3:.1f} ms wall, {cpu * 1e3:.1f} ms CPU per batch)"
    )
  # The training default p = 0.5, every fit against skipping the chunks with
  # no perturbed sample (what make_prepare_inputs does on one CPU device for
  # the solvers of `perturb.WORTH_SKIPPING`).
  # What the skip saves depends on how many samples a key perturbs, so each
  # run draws another key, and the two are called alternately on it.
  half = perturb.PerturbParams(probability=0.5)
  variants = {
      skip: jax.jit(
          lambda samples, keys, skip=skip: perturb.perturb_batch(
              samples, half, keys, skip_unperturbed=skip
          )
      )
      for skip in (False, True)
  }
  run_keys = [
      jax.random.split(jax.random.key(run), args.batch)
      for run in range(max(args.runs, 8))
  ]
  spans = timing.interleaved_wall_and_cpu(
      variants, [(batch, keys) for keys in run_keys]
  )
  for skip, name in ((False, "every fit"), (True, "skipping")):
    wall, cpu = np.median(spans[skip], axis=0)
    print(
        f"{'p=0.5, ' + name:>22}: {args.batch / wall:9.0f} samples/s "
        f"({wall * 1e3:.1f} ms wall, {cpu * 1e3:.1f} ms CPU per batch)"
    )
  ratio = np.median(spans[False] / spans[True], axis=0)
  perturbed = [
      int(np.sum(jax.vmap(perturb.applies, in_axes=(0, None))(keys, half)))
      for keys in run_keys
  ]
  print(
      f"p=0.5, skipping unperturbed fits: {ratio[0]:.2f}x faster (wall), "
      f"{ratio[1]:.2f}x (CPU), median of per-key ratios over {len(run_keys)} "
      f"keys perturbing {min(perturbed)}-{max(perturbed)} of {args.batch} "
      "samples; batches of multiples of 64 only"
  )
  default = timings[f"perturb {perturb.DEFAULT_SOLVER}"]
  # On a shared machine the wall rate also counts other work's share of the
  # cores; the rate per CPU second is what a quiet core would give.
  print(
      goals.goal_line(
          goals.PERTURBATION_RATE,
          args.batch / default[0],
          f"{perturb.DEFAULT_SOLVER}, batch {args.batch} (the goal is for 64); "
          f"{args.batch / default[1]:,.0f} samples per CPU second",
      )
  )
  for solver in perturb.SOLVERS:
    if solver != perturb.DEFAULT_SOLVER:
      ratio = timings[f"perturb {solver}"] / default
      print(
          f"perturb {perturb.DEFAULT_SOLVER} vs {solver}: "
          f"{ratio[0]:.2f}x faster (wall), {ratio[1]:.2f}x (CPU)"
      )


if __name__ == "__main__":
  flag_args.run(define_flags, main)
