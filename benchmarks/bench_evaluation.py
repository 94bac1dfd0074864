r"""Evaluation of one trained cell, whole command, against an earlier checkout.

  python -m benchmarks.bench_evaluation --workdir /tmp/model_new \
      --baseline_repo /tmp/old_checkout --baseline_workdir /tmp/model_old \
      --rounds 2 --extra=--config.eval.pictures=false

Times `python -m experiments.evaluate --workdir WORKDIR` (what a sweep does
after training a cell: open loop, then closed loop in the modes the saved
config names; the study preset runs both, log replay and reactive agents)
in a subprocess, start-up included, into a fresh output folder each time;
with --baseline_repo, the same command of that checkout on its own workdir
(the same checkpoint, saved with that checkout's config), alternately, so
the ratio comes from one run. Run each once first (`--warmup`, default on):
the first evaluation of a workdir generates its validation data and records,
which is not the evaluation's time. Prints wall and CPU seconds (of the
command and its children) and the goal line: this checkout's time at most
half of the baseline's (issue 32, against dfffc65). On a shared machine the
CPU figure depends least on what else runs. `--compilation_cache`: see
`main`.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

from absl import flags
import numpy as np

from benchmarks import flag_args
from benchmarks import goals

_REPOSITORY = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_string("workdir", None, "Trained run to evaluate (this code).")
  flags.DEFINE_string(
      "baseline_repo", "", "Checkout of the earlier code (empty: none)."
  )
  flags.DEFINE_string(
      "baseline_workdir", "", "The baseline's workdir (its config.json)."
  )
  flags.DEFINE_integer("rounds", 1, "Timed evaluations of each code.")
  flags.DEFINE_bool("warmup", True, "Evaluate each once, untimed, first.")
  flags.DEFINE_list(
      "extra", [], "Extra flags of this code's experiments.evaluate."
  )
  flags.DEFINE_enum(
      "compilation_cache",
      "cold",
      ["cold", "warm"],
      "This code's persistent compilation cache: empty for every timed run "
      "(a sweep's next cell), or filled by the warm-up (a re-evaluation).",
  )
  flags.mark_flags_as_required(["workdir"])


def _children_cpu_seconds() -> float:
  usage = resource.getrusage(resource.RUSAGE_CHILDREN)
  return usage.ru_utime + usage.ru_stime


def timed_evaluation(
    repository: str, workdir: str, extra=(), cache: str = "off"
) -> tuple:
  """(wall s, CPU s) of one `experiments.evaluate` of `workdir` run from
  `repository`, into a temporary output folder, with `cache` as its
  compilation cache folder ("off": none)."""
  folder = tempfile.mkdtemp(prefix="bench_evaluation_")
  env = dict(os.environ, AVPLAN_COMPILATION_CACHE=cache)
  env.pop("JAX_COMPILATION_CACHE_DIR", None)
  command = [
      sys.executable,
      "-m",
      "experiments.evaluate",
      f"--workdir={workdir}",
      f"--output_dir={os.path.join(folder, 'eval')}",
      *extra,
  ]
  try:
    wall, cpu = time.perf_counter(), _children_cpu_seconds()
    done = subprocess.run(
        command,
        cwd=repository,
        capture_output=True,
        text=True,
        check=False,
        env=env,
    )
    wall, cpu = time.perf_counter() - wall, _children_cpu_seconds() - cpu
  finally:
    shutil.rmtree(folder, ignore_errors=True)
  if done.returncode:
    raise RuntimeError(
        f"{' '.join(command)} in {repository} failed: {done.stderr[-2000:]}"
    )
  return wall, cpu


def main(args):
  """Times the evaluations and prints the goal line.

  This code keeps compiled programs in a persistent cache
  (`avplan_jax.compilation_cache`): `--compilation_cache=cold` (default)
  gives every timed run an empty cache of its own, `warm` one the warm-up
  filled, where even the model's programs hit (the same checkpoint: they
  embed its weights). A sweep's next cell (another checkpoint) finds only
  the weight-free programs cached: about the cold time (issue 32: 3 % less).
  The baseline runs without one (AVPLAN_COMPILATION_CACHE=off; dfffc65 had
  none).
  """
  caches = tempfile.mkdtemp(prefix="bench_evaluation_cache_")
  warm = os.path.join(caches, "warm")
  codes = {"this": (_REPOSITORY, args.workdir, tuple(args.extra))}
  if args.baseline_repo:
    codes["baseline"] = (args.baseline_repo, args.baseline_workdir, ())

  def cache_of(name: str, run: int) -> str:
    if name == "baseline":
      return "off"
    if args.compilation_cache == "warm":
      return warm
    return os.path.join(caches, f"cold_{run}")

  try:
    if args.warmup:
      for name, (repository, workdir, extra) in codes.items():
        timed_evaluation(repository, workdir, extra, cache_of(name, -1))
    times = {name: [] for name in codes}
    for run in range(args.rounds):
      for name, (repository, workdir, extra) in codes.items():
        load = os.getloadavg()[0]
        wall, cpu = timed_evaluation(
            repository, workdir, extra, cache_of(name, run)
        )
        times[name].append((wall, cpu))
        print(
            f"  {name:>8}: {wall:7.1f} s wall, {cpu:7.1f} s CPU (load "
            f"average {load:.1f} on {os.cpu_count()} CPUs)"
        )
  finally:
    shutil.rmtree(caches, ignore_errors=True)
  if "baseline" not in times:
    return
  for index, label in ((0, "wall"), (1, "CPU")):
    ours = np.median([t[index] for t in times["this"]])
    theirs = np.median([t[index] for t in times["baseline"]])
    print(
        goals.goal_line(
            goals.STUDY_EVALUATION_SHARE,
            100 * ours / theirs,
            f"{label}, median of {args.rounds}: {ours:.1f} s against "
            f"{theirs:.1f} s",
        )
    )


if __name__ == "__main__":
  flag_args.run(define_flags, main)
