r"""One command for an accelerator: training, raster, closed-loop and influence rates.

  python -m benchmarks.gpu_suite                 # on one GPU, < 5 minutes
  python -m benchmarks.gpu_suite --tiny          # seconds, on CPU (the test)

Prints, each after a compiling warm-up call:

* train step, `paper` preset (ResNet-50, 224 px, 0.5 m/px) in `--dtype` at
  `--batch`: the full step against the model alone fed premade rasters,
  samples/s and the pipeline's share of the full step (`train_rates`);
* the same for the `cpu` preset's model (resnet_tiny width 16, 112 px, 1 m/px);
* rasters/s of `rasterize_batch` at `--batch` for both presets' rasters;
* closed loop: simulated steps/s of one vmapped rollout of `--scenes` scenes,
  next to that planner's own batched inference rate (`loop_rates`);
* influence: masked predictions/s of `agent_influence` on
  `--influence_batch` samples;
* the device's peak memory in use ("n/a" where the backend has none, e.g. CPU).

`--tiny` shrinks every size (`TINY`); its figures are then only a smoke test.
"""

from __future__ import annotations

import time
from typing import NamedTuple

from absl import flags
import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax import cli
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.data import samples as samples_lib
from avplan_jax.evaluation import closed_loop
from avplan_jax.evaluation import influence
from avplan_jax.evaluation import scene_batching
from avplan_jax.pipeline.raster import rasterize
from benchmarks import bench_closed_loop
from benchmarks import bench_rasterize
from benchmarks import bench_train_step
from benchmarks import timing
from configs.presets import paper as paper_preset

_TINY = flags.DEFINE_bool("tiny", False, "tiny sizes: a CPU smoke test")
_BATCH = flags.DEFINE_integer("batch", 256, "train and raster batch")
_DTYPE = flags.DEFINE_enum(
    "dtype", "bfloat16", ["bfloat16", "float32"], "model compute dtype"
)
_STEPS = flags.DEFINE_integer("steps", 10, "timed train steps per preset")
_SCENES = flags.DEFINE_integer("scenes", 64, "closed-loop scenes, one batch")
_FRAMES = flags.DEFINE_integer("frames", 41, "frames per closed-loop scene")
_INFLUENCE_BATCH = flags.DEFINE_integer(
    "influence_batch", 16, "samples of the influence call"
)
_RUNS = flags.DEFINE_integer("runs", 3, "timed calls (median) per rate")


class Settings(NamedTuple):
  """Sizes of one suite run (see the flags)."""

  batch: int = 256
  dtype: str = "bfloat16"
  steps: int = 10
  scenes: int = 64
  frames: int = 41
  influence_batch: int = 16
  runs: int = 3
  # Model and raster overrides of the two presets ({} keeps them as they are).
  paper_overrides: tuple = ()
  cpu_overrides: tuple = ()
  # Closed-loop / influence planner: resnet_tiny of this width at this raster.
  loop_width: int = 32
  loop_raster: int = 224
  loop_agents: int = 64
  # Train-step presets timed ("paper", "cpu").
  presets: tuple = ("paper", "cpu")


# `--tiny` shrinks every size (ResNet-50 is swapped for resnet_tiny, rasters
# to 32 px, two scenes of a few frames) so the whole suite runs in seconds on a
# CPU; the figures it prints are then only a smoke test.
TINY = Settings(
    batch=2,
    dtype="float32",
    steps=1,
    scenes=2,
    frames=3,
    influence_batch=1,
    runs=1,
    paper_overrides=(
        ("model.name", "resnet_tiny"),
        ("model.width", 4),
        ("raster.size", (32, 32)),
        ("raster.pixel_size", 2.0),
    ),
    cpu_overrides=(
        ("model.width", 4),
        ("raster.size", (32, 32)),
        ("raster.pixel_size", 2.0),
    ),
    loop_width=4,
    loop_raster=32,
    loop_agents=8,
    # One preset: every train-step compile costs tens of seconds on a CPU,
    # and the two presets run the same code.
    presets=("cpu",),
)


def _presets(settings: Settings):
  """(name, config) of the two train-step presets at the suite's batch/dtype."""
  common = {
      **bench_train_step.DEGRADED,
      "train.batch_size": settings.batch,
      "model.dtype": settings.dtype,
  }
  paper = apply_overrides(
      paper_preset.get_config(),
      {**common, **dict(settings.paper_overrides)},
      "gpu_suite paper",
  )
  cpu = apply_overrides(
      bench_train_step.PRESETS["cpu"][0](),
      {**common, **dict(settings.cpu_overrides)},
      "gpu_suite cpu",
  )
  return tuple(
      (name, config)
      for name, config in (("paper", paper), ("cpu", cpu))
      if name in settings.presets
  )


def train_rates(settings: Settings) -> list[dict]:
  """Per preset: full / model-only samples/s and the pipeline share.

  The full step is degrade -> perturb -> rasterize -> planner -> AdamW, the
  model alone is fed premade rasters (`bench_train_step.bench_config`, fastest
  of `--steps`).
  """
  rows = []
  for name, config in _presets(settings):
    r = bench_train_step.bench_config(config, settings.steps)
    best = r["best"]
    rows.append(
        {
            "preset": name,
            "model": r["model"],
            "raster": r["raster"],
            "full": settings.batch / best["full"],
            "model_only": settings.batch / best["model"],
            "pipeline_share": 1.0 - best["model"] / best["full"],
        }
    )
  return rows


def raster_rates(settings: Settings) -> list[dict]:
  """Per preset: rasters/s of `rasterize_batch` at the suite's batch."""
  samples = jax.device_put(bench_rasterize.realistic_batch(settings.batch))
  rows = []
  for name, config in _presets(settings):
    params = rasterize.RasterParams.from_config(config.raster)
    fn = jax.jit(lambda s, p=params: rasterize.rasterize_batch(s, p))
    seconds = timing.median_seconds(fn, samples, runs=settings.runs)
    rows.append(
        {
            "preset": name,
            "size": params.raster_size,
            "rasters_per_s": settings.batch / seconds,
        }
    )
  return rows


def loop_rates(settings: Settings) -> dict:
  """Closed-loop steps/s, the planner's own rate and influence predictions/s.

  The rollout runs `bench_closed_loop`'s random scenes and tiny planner; that
  planner's own batched inference rate at the same batch (rasters premade) is
  the physical limit of a closed loop that plans every step.
  """
  rng = np.random.default_rng(0)
  scenes = [
      bench_closed_loop.random_scene(
          rng, i, settings.frames, settings.loop_agents, 32
      )
      for i in range(settings.scenes)
  ]
  shape = samples_lib.SampleShape(
      history_frames=1,
      future_frames=12,
      max_agents=settings.loop_agents // 2,
      max_lanes=16,
      max_crosswalks=4,
  )
  size = settings.loop_raster
  raster_params = rasterize.RasterParams(
      raster_size=(size, size), pixel_size=0.5 * 224 / size
  )
  model, variables, policy = bench_closed_loop.random_planner(
      raster_params, shape.future_frames, settings.loop_width
  )
  params = closed_loop.ClosedLoopParams(
      sample_shape=shape,
      start_frame=0,
      max_steps=settings.frames - 1,
      max_deviation_m=4.0,
  )
  batch = jax.device_put(scene_batching.stack_scenes(scenes))
  run = closed_loop.make_rollout_fn(policy, params)
  seconds = timing.median_seconds(run, batch, runs=settings.runs)
  # Only steps of scenes still running count (the rollout stops early).
  steps_per_s = bench_closed_loop.simulated_steps(run(batch)) / seconds

  # The planner alone on one step's rasters (same batch, same weights).
  state = jax.vmap(closed_loop.initial_state, in_axes=(0, None))(batch, 0)
  samples = jax.vmap(lambda s, f, p: samples_lib.build_sample(s, f, p, shape))(
      batch, state.frame, state.pose
  )
  rasters = jax.jit(lambda s: rasterize.rasterize_batch(s, raster_params))(
      samples
  )
  forward = jax.jit(lambda r: model.apply(variables, r, train=False))
  seconds = timing.median_seconds(forward, rasters, runs=settings.runs)
  planner_per_s = settings.scenes / seconds

  frames = jnp.arange(settings.influence_batch) + settings.frames // 2
  frames = jnp.minimum(frames, settings.frames - 1)
  infl_samples = samples_lib.samples_at_frames(scenes[0], frames, shape)
  influence_fn = jax.jit(lambda s: influence.agent_influence(policy, s))
  seconds = timing.median_seconds(
      influence_fn, infl_samples, runs=settings.runs
  )
  predictions = settings.influence_batch * (shape.max_agents + 1)
  return {
      "steps_per_s": steps_per_s,
      "planner_per_s": planner_per_s,
      "influence_per_s": predictions / seconds,
  }


def peak_memory() -> str:
  """Peak bytes in use on device 0 as text, or "n/a" (no `memory_stats`, e.g.
  on CPU)."""
  stats = jax.devices()[0].memory_stats()
  if not stats or "peak_bytes_in_use" not in stats:
    return "n/a"
  return f"{stats['peak_bytes_in_use'] / 2**30:.2f} GiB"


def run_suite(settings: Settings, log=print) -> dict:
  """Runs every section, printing as it goes; returns the figures."""
  start = time.perf_counter()
  log(
      f"jax {jax.__version__} on {jax.device_count()} x "
      f"{jax.devices()[0].device_kind}; batch {settings.batch}, "
      f"{settings.dtype}"
  )
  train = train_rates(settings)
  for r in train:
    log(
        f"train {r['preset']:>5} {r['model']:>11} raster {r['raster']}: full "
        f"{r['full']:9.1f}, model only {r['model_only']:9.1f} samples/s, "
        f"pipeline {100 * r['pipeline_share']:5.1f} %"
    )
  rasters = raster_rates(settings)
  for r in rasters:
    log(
        f"raster {r['preset']:>5} {r['size']}: {r['rasters_per_s']:9.1f} "
        "rasters/s"
    )
  loop = loop_rates(settings)
  log(
      f"closed loop, {settings.scenes} scenes: {loop['steps_per_s']:9.1f} "
      f"steps/s; planner alone {loop['planner_per_s']:9.1f} samples/s "
      f"({100 * loop['steps_per_s'] / loop['planner_per_s']:.0f} % of it)"
  )
  log(f"influence: {loop['influence_per_s']:9.1f} masked predictions/s")
  memory = peak_memory()
  log(
      f"peak device memory: {memory}; suite {time.perf_counter() - start:.0f} s"
  )
  return {
      "train": train,
      "raster": rasters,
      "loop": loop,
      "peak_memory": memory,
  }


def main(argv):
  del argv
  if _TINY.value:
    settings = TINY
  else:
    settings = Settings(
        batch=_BATCH.value,
        dtype=_DTYPE.value,
        steps=_STEPS.value,
        scenes=_SCENES.value,
        frames=_FRAMES.value,
        influence_batch=_INFLUENCE_BATCH.value,
        runs=_RUNS.value,
    )
  run_suite(settings)


if __name__ == "__main__":
  cli.run(main)
