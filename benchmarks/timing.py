"""Timing shared by the benchmarks: median of repeated calls after a warm-up."""

import resource
import time

import jax
import numpy as np


def _clock():
  """(wall, user + system CPU) seconds so far, for this process."""
  usage = resource.getrusage(resource.RUSAGE_SELF)
  return np.array([time.perf_counter(), usage.ru_utime + usage.ru_stime])


def median_wall_and_cpu(fn, *args, runs):
  """Median (wall, CPU) seconds of `fn(*args)`, after a compiling warm-up call.

  CPU time counts every thread of the process, so on a shared machine it is
  the fairer per-core figure.
  """
  times = interleaved_wall_and_cpu({"fn": fn}, [args] * runs)["fn"]
  return np.median(times, axis=0)


def median_seconds(fn, *args, runs):
  """Median wall seconds of `fn(*args)`, after a compiling warm-up call."""
  return float(median_wall_and_cpu(fn, *args, runs=runs)[0])


def interleaved_wall_and_cpu(fns, arg_sets):
  """(wall, CPU) seconds of each of `fns` on each of `arg_sets`, calls alternated.

  Every function is called once per argument set before the next set, so a
  machine that slows down or speeds up part way affects all of them alike
  (timing them one after the other gave ratios off by 1.5x on this 2-core
  machine). Each function is warmed up (compiled) on the first set first.

  Args:
    fns: {name: fn}.
    arg_sets: sequence of argument tuples.

  Returns:
    {name: (len(arg_sets), 2) array} of (wall, CPU) seconds per call.
  """
  for fn in fns.values():
    jax.block_until_ready(fn(*arg_sets[0]))
  times = {name: [] for name in fns}
  for args in arg_sets:
    for name, fn in fns.items():
      start = _clock()
      jax.block_until_ready(fn(*args))
      times[name].append(_clock() - start)
  return {name: np.array(spans) for name, spans in times.items()}
