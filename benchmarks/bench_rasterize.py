r"""Rasterizer throughput on CPU: rasters per second at batch 64.

  taskset -c 0 python -m benchmarks.bench_rasterize    # one core

Inputs are realistic (per sample ~50 valid agents of 64 slots with a 10-frame
history, ~60 lane chunks of 16 points of 96 slots, 4 crosswalks of 16 slots)
and drawn with the default 224 x 224, 0.5 m raster. Each configuration is timed
after a warm-up call, as the median of a few runs of the jitted
`rasterize_batch` (a loop over samples on CPU). Rates are given per second of
wall time and of CPU time (user + system): on a shared machine the CPU time is
the fairer per-core figure. For scale, the script also times writing a
(batch, H, W, C) float32 array: at batch 64 that array is fresh memory on every
call, and the kernel's page zeroing alone bounds any float32 rasterizer.
"""

from __future__ import annotations

from absl import flags
import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.data import structs
from avplan_jax.pipeline.raster import rasterize as raster
from benchmarks import flag_args
from benchmarks import goals
from benchmarks import timing


def _lane_chunks(
    rng, num_lanes, valid_lanes, points, spacing_m=2.0, width_m=3.5
):
  """(L, P, 2) left/right boundaries of gently curving lanes, and validity."""
  start = rng.uniform([-25, -50], [80, 50], (num_lanes, 2))
  heading = rng.uniform(-np.pi, np.pi, num_lanes)[:, None]
  curvature = rng.uniform(-0.02, 0.02, num_lanes)[:, None]
  arc = spacing_m * np.arange(points)[None]
  yaw = heading + curvature * arc
  # Midpoint integration of the heading: a smooth arc of `points` points.
  step = np.stack([np.cos(yaw), np.sin(yaw)], -1) * spacing_m
  centre = start[:, None] + np.concatenate(
      [np.zeros((num_lanes, 1, 2)), np.cumsum(step[:, :-1], axis=1)], axis=1
  )
  normal = np.stack([-np.sin(yaw), np.cos(yaw)], -1) * (width_m / 2)
  valid = np.zeros((num_lanes, points), bool)
  valid[:valid_lanes] = True
  left = np.where(valid[..., None], centre + normal, 0.0)
  right = np.where(valid[..., None], centre - normal, 0.0)
  return left.astype(np.float32), right.astype(np.float32), valid


def realistic_sample(
    rng,
    history=10,
    agents=64,
    valid_agents=50,
    lanes=96,
    valid_lanes=60,
    lane_points=16,
    crosswalks=16,
    valid_crosswalks=4,
    crosswalk_points=8,
    future=12,
) -> structs.Sample:
  """One unbatched `Sample` of plausible traffic around the ego (numpy)."""
  frames = history + 1
  position = rng.uniform([-25, -50], [80, 50], (agents, 2))
  yaw = rng.uniform(-np.pi, np.pi, agents)
  speed = rng.uniform(0, 12, agents)
  ago = np.arange(frames) / structs.FRAME_RATE_HZ
  direction = np.stack([np.cos(yaw), np.sin(yaw)], -1)
  agent_xy = position[:, None] - speed[:, None, None] * ago[None, :, None] * (
      direction[:, None]
  )
  exists = np.arange(agents) < valid_agents
  agent_valid = exists[:, None] & (rng.random((agents, frames)) < 0.95)
  agent_valid[:, 0] = exists
  extent = np.where(
      (rng.random(agents) < 0.1)[:, None], [12.0, 2.5], [4.5, 1.9]
  )
  lane_left, lane_right, lane_valid = _lane_chunks(
      rng, lanes, valid_lanes, lane_points
  )
  crosswalk = np.zeros((crosswalks, crosswalk_points, 2), np.float32)
  crosswalk_valid = np.zeros((crosswalks, crosswalk_points), bool)
  for c in range(valid_crosswalks):
    centre = rng.uniform([0, -30], [60, 30])
    angle = rng.uniform(0, np.pi)
    rotation = np.array(
        [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    )
    square = np.array([[-2, -6], [2, -6], [2, 6], [-2, 6]], np.float64)
    crosswalk[c, :4] = centre + square @ rotation.T
    crosswalk_valid[c, :4] = True

  def zeros(*shape, dtype=np.float32):
    return np.zeros(shape, dtype)

  return structs.Sample(
      scene_index=np.int32(0),
      frame_index=np.int32(history),
      ego_pose=zeros(3),
      ego_extent=np.float32([structs.EGO_LENGTH_M, structs.EGO_WIDTH_M]),
      ego_history_xy=np.stack([-8.0 * ago, np.zeros(frames)], -1).astype(
          np.float32
      ),
      ego_history_yaw=zeros(frames),
      ego_history_valid=np.ones(frames, bool),
      ego_future_xy=zeros(future, 2),
      ego_future_yaw=zeros(future),
      ego_future_valid=np.ones(future, bool),
      agent_xy=np.where(agent_valid[..., None], agent_xy, 0).astype(np.float32),
      agent_yaw=np.where(agent_valid, yaw[:, None], 0).astype(np.float32),
      agent_extent=np.where(exists[:, None], extent, 0).astype(np.float32),
      agent_velocity=zeros(agents, 2),
      agent_label=np.full(agents, structs.L5_LABEL_INDEX["CAR"], np.int32),
      agent_track_id=np.where(exists, np.arange(agents), -1).astype(np.int32),
      agent_valid=agent_valid,
      agent_future_xy=zeros(agents, future, 2),
      agent_future_yaw=zeros(agents, future),
      agent_future_valid=zeros(agents, future, dtype=bool),
      map=structs.MapPolylines(
          lane_left=lane_left,
          lane_right=lane_right,
          lane_valid=lane_valid,
          lane_state=rng.integers(0, 5, lanes).astype(np.int32),
          crosswalk=crosswalk,
          crosswalk_valid=crosswalk_valid,
      ),
  )


def realistic_batch(batch, seed=0) -> structs.Sample:
  rng = np.random.default_rng(seed)
  samples = [realistic_sample(rng) for _ in range(batch)]
  return jax.tree_util.tree_map(lambda *x: jnp.asarray(np.stack(x)), *samples)


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_integer("batch", 64, "samples per batch")
  flags.DEFINE_integer("runs", 5, "timed calls (median) per figure")
  flags.DEFINE_enum(
      "dtype",
      "float32",
      list(raster.OUTPUT_DTYPES),
      "raster output dtype (config.raster.dtype)",
  )
  flags.DEFINE_bool(
      "map-coverage", False, "exact-coverage map (config.raster.map_coverage)"
  )


def main(args):
  samples = realistic_batch(args.batch)
  print(
      f"jax {jax.__version__} on {jax.devices()[0].device_kind}, batch "
      f"{args.batch}, median of {args.runs} runs; rasters per second of wall "
      f"time and of CPU time (user + system, all threads); map_coverage "
      f"{args.map_coverage}"
  )
  walls = {}
  cpus = {}
  for history in (0, 10):
    for map_layers in (False, True):
      params = raster.RasterParams(
          history_frames=history,
          map_layers=map_layers,
          map_coverage=args.map_coverage,
          output_dtype=args.dtype,
      )
      fn = jax.jit(raster.rasterize_batch, static_argnames="params")
      wall, cpu = timing.median_wall_and_cpu(
          lambda s, p=params, f=fn: f(s, params=p), samples, runs=args.runs
      )
      walls[history, map_layers] = wall
      cpus[history, map_layers] = cpu
      width, height = params.raster_size
      shape = (args.batch, height, width, raster.num_channels(params))
      fill = jax.jit(lambda x, shape=shape: jnp.broadcast_to(x, shape) + 1)
      floor_wall, floor_cpu = timing.median_wall_and_cpu(
          fill, jnp.zeros((), args.dtype), runs=args.runs
      )
      print(
          f"history {history:2d}  map {str(map_layers):5s}  channels "
          f"{shape[-1]:2d}:  wall {args.batch / wall:6.0f}/s  CPU "
          f"{args.batch / cpu:6.0f}/s   (writing a {args.dtype} array of that "
          f"size alone: wall {args.batch / floor_wall:6.0f}/s, CPU "
          f"{args.batch / floor_cpu:6.0f}/s)"
      )
  # Issue 14 asks for the map layers to be "a small share" (no number).
  print(
      "map layers' share of the raster's wall time: "
      + ", ".join(
          f"history {h}: {1 - walls[h, False] / walls[h, True]:.0%}"
          for h in (0, 10)
      )
  )
  # The goal is set for the paper's raster: history 0, map, exact coverage,
  # uint8; other flags print the same line for comparison.
  print(
      goals.goal_line(
          goals.WHOLE_RASTER_RATE,
          args.batch / cpus[0, True],
          f"history 0, map, map_coverage {args.map_coverage}, {args.dtype}, "
          "per second of CPU time",
      )
  )


if __name__ == "__main__":
  flag_args.run(define_flags, main)
