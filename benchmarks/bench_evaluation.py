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
CPU figure depends least on what else runs.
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
  flags.mark_flags_as_required(["workdir"])


def _children_cpu_seconds() -> float:
  usage = resource.getrusage(resource.RUSAGE_CHILDREN)
  return usage.ru_utime + usage.ru_stime


def timed_evaluation(repository: str, workdir: str, extra=()) -> tuple:
  """(wall s, CPU s) of one `experiments.evaluate` of `workdir` run from
  `repository`, into a temporary output folder."""
  folder = tempfile.mkdtemp(prefix="bench_evaluation_")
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
        command, cwd=repository, capture_output=True, text=True, check=False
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
  codes = {"this": (_REPOSITORY, args.workdir, tuple(args.extra))}
  if args.baseline_repo:
    codes["baseline"] = (args.baseline_repo, args.baseline_workdir, ())
  if args.warmup:
    for repository, workdir, extra in codes.values():
      timed_evaluation(repository, workdir, extra)
  times = {name: [] for name in codes}
  for _ in range(args.rounds):
    for name, (repository, workdir, extra) in codes.items():
      load = os.getloadavg()[0]
      wall, cpu = timed_evaluation(repository, workdir, extra)
      times[name].append((wall, cpu))
      print(
          f"  {name:>8}: {wall:7.1f} s wall, {cpu:7.1f} s CPU (load average "
          f"{load:.1f} on {os.cpu_count()} CPUs)"
      )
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
