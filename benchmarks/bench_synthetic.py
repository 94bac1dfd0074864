r"""Synthetic data generation throughput: hours of driving generated per minute.

  python -m benchmarks.bench_synthetic [--hours=0.25] [--workers=2]

End to end, as `experiments.make_synthetic` runs it: city, simulation,
perception, zarr writing (a fresh dataset in a temporary folder). Prints wall
time and CPU time of the parent and its worker processes; on a shared machine
the CPU-time figure ("per CPU minute") is the one that does not depend on what
else is running. Goal: >= 10 h of driving per minute (24 scenes/s).
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time

from absl import app
from absl import flags

from avplan_jax import cli
from avplan_jax.synthetic.dataset import generate
from benchmarks import goals

_HOURS = flags.DEFINE_float("hours", 0.25, "Hours of driving to generate.")
_WORKERS = flags.DEFINE_integer(
    "workers", None, "Worker processes (default: generate's own choice)."
)
_BLOCK_SCENES = flags.DEFINE_integer(
    "block_scenes",
    generate.BLOCK_SCENES,
    "Scenes per block handed to a worker.",
)


def _cpu_seconds() -> float:
  own = resource.getrusage(resource.RUSAGE_SELF)
  children = resource.getrusage(resource.RUSAGE_CHILDREN)
  return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main(argv) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  hours_asked = _HOURS.value
  folder = tempfile.mkdtemp(prefix="bench_synthetic_")
  try:
    out = os.path.join(folder, "data")
    wall, cpu = time.perf_counter(), _cpu_seconds()
    generate.generate_dataset(
        out,
        hours_asked,
        seed=0,
        workers=_WORKERS.value,
        block_scenes=_BLOCK_SCENES.value,
        progress=False,
    )
    wall, cpu = time.perf_counter() - wall, _cpu_seconds() - cpu
    scenes = generate.scenes_for_hours(hours_asked)
    hours = scenes * generate.FRAMES_PER_SCENE / 36_000
    print(
        f"{scenes} scenes ({hours:.3f} h of driving) in {wall:.1f} s wall, "
        f"{cpu:.1f} s CPU; load average {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} CPUs"
    )
    print(
        f"  {hours / wall * 60:.2f} h per minute ({scenes / wall:.2f} scenes/s) "
        f"wall clock"
    )
    print(
        f"  {hours / cpu * 60:.2f} h per CPU minute "
        f"({scenes / cpu:.2f} scenes per CPU second)"
    )
    print(goals.goal_line(goals.SYNTHETIC_RATE, hours / wall * 60, "wall"))
  finally:
    shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
  cli.run(main)
