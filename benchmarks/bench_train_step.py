r"""Training throughput: the full step (pipeline + model) against the model alone.

  python -m benchmarks.bench_train_step                       # both presets, CPU
  python -m benchmarks.bench_train_step --presets cpu_study   # resnet18, batch 64
  python -m benchmarks.bench_train_step --presets study       # as configured
  python -m benchmarks.bench_train_step --presets cpu --steps 10 --host_devices 1
  python -m benchmarks.bench_train_step --presets paper --batch 64 \
      --dtype bfloat16 --steps 20                             # on a GPU

For each preset it times, after a compiling warm-up step:
  full:      the jitted train step on a batch of `Sample`s: degrade -> perturb ->
             rasterize -> planner -> loss -> AdamW update, all on device;
  model:     the same step fed the batch's pre-made rasters (no pipeline);
  pipeline:  degrade -> perturb -> rasterize alone.
and prints samples per second (of the fastest and of the median step) and the
pipeline's share of the full step, estimated as 1 - model / full and as
pipeline alone / full (the two agree when XLA neither overlaps nor fuses the
pipeline with the model), from the fastest steps: on a shared CPU the fastest
call is the one least disturbed by other work. The presets and inputs:
`bench_preset`, `bench_config`.
"""

from __future__ import annotations

import time

from absl import flags
import jax
import numpy as np

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.train import host_devices
from avplan_jax.train import inputs
from avplan_jax.train import starting_state
from avplan_jax.train import phases
from avplan_jax.train import sharding
from avplan_jax.train import step as step_lib
from benchmarks import bench_rasterize
from benchmarks import flag_args
from benchmarks import goals
from configs import base
from configs.presets import cpu as cpu_preset
from configs.presets import paper as paper_preset
from configs.presets import study as study_preset

PRESETS = {
    # (config maker, CPU batch, CPU steps, accelerator batch, accelerator steps)
    "cpu": (
        lambda: apply_overrides(
            cpu_preset.get_config(),
            {"model.name": "resnet_tiny", "model.width": 16},
            "bench cpu",
        ),
        16,
        10,
        64,
        20,
    ),
    # The cpu preset as the study's CPU runs train it (resnet18 width 16,
    # batch 64, where perturb_batch skips the chunks nobody is perturbed in).
    "cpu_study": (cpu_preset.get_config, 64, 5, 64, 20),
    # The study preset as configured (issue 32's third preset).
    "study": (study_preset.get_config, 32, 10, 32, 20),
    "paper": (paper_preset.get_config, 2, 2, 64, 20),
}
DEGRADED = {
    "degrade.range_m": 40.0,
    "degrade.fov_deg": 130.0,
    "degrade.iou": 0.7,
    "degrade.rotation_noise_deg": 10.0,
}


def _timed(fn, *args):
  """(seconds, result) of one call, waiting for the result."""
  start = time.perf_counter()
  result = jax.block_until_ready(fn(*args))
  return time.perf_counter() - start, result


def bench_preset(name: str, batch_size: int, dtype: str, steps: int) -> dict:
  """Seconds per step of the full step, the model alone and the pipeline.

  Presets: "cpu" (configs/presets/cpu.py but with resnet_tiny: 112 x 112 at
  1 m/px), "cpu_study" (configs/presets/cpu.py as it is: resnet18 width 16)
  and "paper" (configs/presets/paper.py: ResNet-50, 224 x 224 at 0.5 m/px).
  The degradation is set to a 40 m / 130 deg sensor with noise, so every part
  of the pipeline does work.
  """
  make_config = PRESETS[name][0]
  config = apply_overrides(
      make_config(),
      {**DEGRADED, "train.batch_size": batch_size, "model.dtype": dtype},
      f"bench {name}",
  )
  return {"preset": name, **bench_config(config, steps)}


def bench_config(config, steps: int) -> dict:
  """`bench_preset`'s timings for any config (its batch size, model, raster),
  on a CPU over all the host devices of the process (`--host_devices`).

  Inputs are `bench_rasterize`'s realistic samples (~50 agents, ~60 lane
  chunks, 4 crosswalks).
  """
  if jax.default_backend() == "cpu":  # the host devices this process has
    config = apply_overrides(
        config,
        {"train.host_devices": len(jax.local_devices(backend="cpu"))},
        "bench host devices",
    )
  batch_size, dtype = config.train.batch_size, config.model.dtype
  samples = bench_rasterize.realistic_batch(batch_size)
  phase = phases.Phase("train", 1, config.train.learning_rate, True)
  plan = phases.plan_phase(config, phase, steps_per_epoch=1000)
  prepare_inputs = inputs.make_prepare_inputs(config, mesh=plan.mesh)
  replicated = sharding.replicated_sharding(plan.mesh)
  batch_shard = sharding.batch_sharding(plan.mesh)
  samples = sharding.host_batch_to_global(jax.device_get(samples), batch_shard)

  def train_step(prepare):
    return step_lib.make_train_step(
        prepare,
        seed=config.seed,
        yaw_weight=config.train.yaw_weight,
        learning_rate_fn=plan.schedule,
        state_sharding=replicated,
        batch_sharding=batch_shard,
    )

  pipeline = jax.jit(lambda s, key: prepare_inputs(s, key, True))
  key = step_lib.step_key(config.seed, 0)
  # (rasters, target) of this batch, laid out as the step takes its batch.
  premade = jax.device_put(pipeline(samples, key), batch_shard)
  start = time.perf_counter()
  state = starting_state.initial_state(plan, config.seed, premade[0].shape[1:])
  jax.block_until_ready(state)
  init_seconds = time.perf_counter() - start

  full_step = train_step(prepare_inputs)
  # The model-only step gets (rasters, target) where a Sample would go.
  model_step = train_step(lambda premade, key, train: premade)
  state = full_step(state, samples)[0]  # compiles
  state = model_step(state, premade)[0]  # compiles
  times = {"full": [], "model": [], "pipeline": []}
  # Interleaved, so a change of machine load hits all three alike.
  for _ in range(steps):
    seconds, (state, _) = _timed(full_step, state, samples)
    times["full"].append(seconds)
    seconds, (state, _) = _timed(model_step, state, premade)
    times["model"].append(seconds)
    times["pipeline"].append(_timed(pipeline, samples, key)[0])
  # The fastest call is the least disturbed by other work on the machine (a
  # shared CPU makes medians wander); the median is kept for reference.
  best = {k: float(np.min(v)) for k, v in times.items()}
  median = {k: float(np.median(v)) for k, v in times.items()}
  return {
      "model": config.model.name,
      "dtype": dtype,
      "raster": tuple(premade[0].shape[1:]),
      "batch": batch_size,
      "init_s": init_seconds,
      "best": best,
      "median": median,
  }


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_string(
      "presets", "cpu,paper", "comma-separated: " + ", ".join(PRESETS)
  )
  flags.DEFINE_integer(
      "batch", 0, "global batch (0: the preset's default for the platform)"
  )
  flags.DEFINE_enum(
      "dtype", "float32", ["float32", "bfloat16"], "model compute dtype"
  )
  flags.DEFINE_integer(
      "steps",
      0,
      "timed steps after the warm-up (0: the preset's default for the "
      "platform)",
  )
  define_host_devices_flag()


def define_host_devices_flag() -> None:
  """--host_devices: the CPU devices the batch is split over, as training's
  `train.host_devices` (default: the base config's)."""
  flags.DEFINE_integer(
      "host_devices",
      base.get_config().train.host_devices,
      "CPU host devices the batch is split over (train.host_devices; set "
      "before JAX starts, unused on a GPU)",
  )


def main(args):
  host_devices.request(args.host_devices)  # before JAX starts
  on_cpu = jax.default_backend() == "cpu"
  print(
      f"jax {jax.__version__} on {jax.device_count()} x "
      f"{jax.devices()[0].device_kind}; compute dtype {args.dtype}; steps "
      "timed after a compiling warm-up step"
  )
  for name in args.presets.split(","):
    if name not in PRESETS:
      raise SystemExit(
          f"--presets: unknown preset {name!r}; one of " f"{sorted(PRESETS)}"
      )
    _, cpu_batch, cpu_steps, batch, steps = PRESETS[name]
    batch = args.batch or (cpu_batch if on_cpu else batch)
    steps = args.steps or (cpu_steps if on_cpu else steps)
    r = bench_preset(name, batch, args.dtype, steps)
    best, median = r["best"], r["median"]
    share = 1.0 - best["model"] / best["full"]
    print(
        f"{r['preset']:>5} {r['model']:>11} raster {r['raster']} batch "
        f"{r['batch']}, {steps} steps (fastest / median):"
    )
    for part in ("full", "model", "pipeline"):
      print(
          f"      {part:>8}: {r['batch'] / best[part]:8.1f} / "
          f"{r['batch'] / median[part]:8.1f} samples/s  "
          f"({best[part] * 1e3:8.1f} / {median[part] * 1e3:8.1f} ms/step)"
      )
    alone = best["pipeline"] / best["full"]
    print(
        f"      pipeline share of the full step: {100 * share:.1f}% "
        f"(1 - model / full), {100 * alone:.1f}% (pipeline alone / full); "
        f"init {r['init_s']:.1f} s"
    )
    print(
        "      "
        + goals.goal_line(
            goals.PIPELINE_SHARE,
            100 * share,
            f"preset {name} (the issue's figure: preset cpu)",
        )
    )


if __name__ == "__main__":
  flag_args.run(define_flags, main)
