r"""Estimated wall time of the whole study (all six experiments) at one preset.

  python -m benchmarks.bench_study                    # the study preset
  python -m benchmarks.bench_study --preset cpu --steps 5

Times a few train steps (`bench_train_step.bench_config`, fastest of `--steps`
after a compiling one) and a few evaluation forward passes (rasterize + planner,
batch `eval.batch_size`) of the preset's model, then counts the work of every
sweep the study runs, each in its own workdir as `results/<sweep>/` holds them
(quality grid and fine-tune grid share one, so the grid's base models are
trained once; runs of one workdir that share a training key train once; what
is counted: `sweep_work`).

Closed-loop steps also rebuild the sample at the simulated pose and scenes end
early at a collision, so the closed-loop part is a rough figure; synthetic data
and record building (minutes) are left out. The fastest step is the one least
disturbed by other work on a shared CPU, so the estimate is a lower bound there.
"""

from __future__ import annotations

import time

from absl import flags
import jax
import numpy as np

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.evaluation import policies
from avplan_jax.model import planner
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.sweeps import cost
from avplan_jax.sweeps import plan
from avplan_jax.train import host_devices
from avplan_jax.train import state as state_lib
from benchmarks import bench_rasterize
from benchmarks import bench_train_step
from benchmarks import flag_args
from configs import presets
from configs.sweeps import (
    finetune_grid,
    geometric,
    influence,
    quality_grid,
    quantity_quality,
)

# Sweeps of the study, grouped by workdir (a workdir's runs share training).
WORKDIRS = {
    "quality_grid": (quality_grid, finetune_grid),
    "geometric": (geometric,),
    "quantity_quality": (quantity_quality,),
    "influence": (influence,),
}


def eval_seconds_per_sample(config, repeats: int) -> float:
  """Fastest seconds per sample of rasterize + planner forward (eval mode)."""
  batch = config.eval.batch_size
  model = planner.planner_from_config(config)
  params = rasterize.RasterParams.from_config(config.raster)
  width, height = params.raster_size
  variables = state_lib.init_variables(
      model,
      jax.random.key(0),
      (1, height, width, rasterize.num_channels(params)),
  )
  policy = jax.jit(policies.make_model_policy(model.apply, variables, params))
  samples = bench_rasterize.realistic_batch(batch)
  jax.block_until_ready(policy(samples))  # compiles
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(policy(samples))
    times.append(time.perf_counter() - start)
  return float(np.min(times)) / batch


def sweep_work(modules, preset: str) -> cost.Work:
  """Counted work of one workdir's sweeps (`avplan_jax.sweeps.cost.count_work`:
  each base model trained and each evaluation made once)."""
  return cost.count_work(
      run
      for module in modules
      for run in plan.expand(module.get_config(preset))
  )


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_enum("preset", "study", list(presets.NAMES), "config preset")
  flags.DEFINE_integer(
      "steps", 3, "timed train steps / eval batches after the warm-up"
  )
  bench_train_step.define_host_devices_flag()


def main(args):
  host_devices.request(args.host_devices)  # before JAX starts
  config = presets.get(args.preset)
  print(
      f"jax {jax.__version__} on {jax.device_count()} x "
      f"{jax.devices()[0].device_kind}; preset {args.preset}: {config.model.name} "
      f"width {config.model.width}, raster {tuple(config.raster.size)}, batch "
      f"{config.train.batch_size}"
  )
  degraded = apply_overrides(config, bench_train_step.DEGRADED, "bench study")
  step_s = bench_train_step.bench_config(degraded, args.steps)["best"]["full"]
  forward_s = eval_seconds_per_sample(config, args.steps)
  print(
      f"train step {step_s:.3f} s ({config.train.batch_size / step_s:.1f} "
      f"samples/s); evaluation {1 / forward_s:.1f} samples/s"
  )
  total = 0.0
  for name, modules in WORKDIRS.items():
    work = sweep_work(modules, args.preset)
    seconds = (
        work.train_steps + work.finetune_steps
    ) * step_s + work.forwards * forward_s
    total += seconds
    print(
        f"  {name:17s} {work.runs:3d} runs, {work.train_steps:8.0f} train + "
        f"{work.finetune_steps:6.0f} fine-tune steps, "
        f"{work.forwards / 1e6:6.2f} M eval forwards: {seconds / 3600:6.2f} h"
    )
  print(f"study total: {total / 3600:.1f} h")


if __name__ == "__main__":
  flag_args.run(define_flags, main)
