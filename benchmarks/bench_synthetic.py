r"""Synthetic data generation throughput: hours of driving generated per minute.

  python -m benchmarks.bench_synthetic [--hours=0.25] [--workers=2]
  python -m benchmarks.bench_synthetic --hours=2 --whole_command \
      --world_seeds=per_run,shared --rounds=2     # issue 32's figure

End to end, as `experiments.make_synthetic` runs it: city, simulation,
perception, zarr writing (a fresh dataset in a temporary folder); with
`--whole_command` the command itself is timed in a subprocess, start-up and
imports included. `--world_seeds` names the training worlds timed, as
`data.world_seeds` picks them for run seed `--run_seed` (`provision.
world_seed`): "shared" is world 0, "per_run" the run seed's own world; several
are timed alternately, `--rounds` times each, so their ratio comes from one
run. Prints wall time and CPU time of the parent and its worker processes; on
a shared machine the CPU-time figure ("per CPU minute") is the one that does
not depend on what else is running. Goal: >= 10 h of driving per minute (24
scenes/s), wall clock.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

from absl import app
from absl import flags

from avplan_jax import cli
from avplan_jax.synthetic.dataset import generate
from avplan_jax.workflows import provision
from benchmarks import goals
from configs import base

_HOURS = flags.DEFINE_float("hours", 0.25, "Hours of driving to generate.")
_WORKERS = flags.DEFINE_integer(
    "workers", None, "Worker processes (default: generate's own choice)."
)
_BLOCK_SCENES = flags.DEFINE_integer(
    "block_scenes",
    generate.BLOCK_SCENES,
    "Scenes per block handed to a worker.",
)
_WORLD_SEEDS = flags.DEFINE_list(
    "world_seeds",
    ["shared"],
    "Training worlds to time, as data.world_seeds picks them: shared, "
    "per_run (comma-separated: timed alternately).",
)
_RUN_SEED = flags.DEFINE_integer(
    "run_seed", 0, "Run seed (config.seed) whose per_run world is timed."
)
_ROUNDS = flags.DEFINE_integer("rounds", 1, "Times each world is timed.")
_WHOLE_COMMAND = flags.DEFINE_bool(
    "whole_command",
    False,
    "Time `python -m experiments.make_synthetic` in a subprocess (start-up "
    "and imports included) instead of the generator in this process.",
)
_REPOSITORY = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cpu_seconds() -> float:
  own = resource.getrusage(resource.RUSAGE_SELF)
  children = resource.getrusage(resource.RUSAGE_CHILDREN)
  return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def training_world_seed(world_seeds: str, run_seed: int) -> int:
  """The training world's seed of run seed `run_seed` under
  `data.world_seeds` (the base config's synthetic_seed)."""
  config = base.get_config()
  config.data.world_seeds = world_seeds
  config.seed = run_seed
  return provision.world_seed(config, "train")


def _generate(out: str, hours: float, seed: int) -> None:
  """One fresh dataset in `out`, in this process or as the whole command."""
  if not _WHOLE_COMMAND.value:
    generate.generate_dataset(
        out,
        hours,
        seed=seed,
        workers=_WORKERS.value,
        block_scenes=_BLOCK_SCENES.value,
        progress=False,
    )
    return
  command = [
      sys.executable,
      "-m",
      "experiments.make_synthetic",
      f"--hours={hours}",
      f"--seed={seed}",
      f"--out={out}",
      f"--block_scenes={_BLOCK_SCENES.value}",
  ]
  if _WORKERS.value:
    command.append(f"--workers={_WORKERS.value}")
  subprocess.run(command, cwd=_REPOSITORY, check=True, capture_output=True)


def main(argv) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  hours_asked = _HOURS.value
  scenes = generate.scenes_for_hours(hours_asked)
  hours = scenes * generate.FRAMES_PER_SCENE / 36_000
  seeds = {
      mode: training_world_seed(mode, _RUN_SEED.value)
      for mode in _WORLD_SEEDS.value
  }
  how = "whole command" if _WHOLE_COMMAND.value else "in process"
  print(
      f"{scenes} scenes ({hours:.3f} h of driving) per dataset, {how}; "
      f"worlds {seeds}; {os.cpu_count()} CPUs"
  )
  walls = {mode: [] for mode in seeds}
  for _ in range(_ROUNDS.value):
    for mode, seed in seeds.items():
      folder = tempfile.mkdtemp(prefix="bench_synthetic_")
      try:
        load = os.getloadavg()[0]
        wall, cpu = time.perf_counter(), _cpu_seconds()
        _generate(os.path.join(folder, "data"), hours_asked, seed)
        wall, cpu = time.perf_counter() - wall, _cpu_seconds() - cpu
      finally:
        shutil.rmtree(folder, ignore_errors=True)
      walls[mode].append(wall)
      print(
          f"  {mode:>7} world {seed}: {wall:.1f} s wall, {cpu:.1f} s CPU "
          f"(load average {load:.1f}): {hours / wall * 60:.2f} h per minute "
          f"({scenes / wall:.2f} scenes/s), {hours / cpu * 60:.2f} h per CPU "
          "minute"
      )
  for mode, times in walls.items():
    rate = hours / min(times) * 60
    print(goals.goal_line(goals.SYNTHETIC_RATE, rate, f"{mode} world, {how}"))
  if len(walls) > 1:
    first, *others = walls
    for other in others:
      print(
          f"{first} / {other} wall time (fastest of each): "
          f"{min(walls[first]) / min(walls[other]):.2f}"
      )


if __name__ == "__main__":
  cli.run(main)
