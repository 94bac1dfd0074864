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
  jax.block_until_ready(fn(*args))
  times = []
  for _ in range(runs):
    start = _clock()
    jax.block_until_ready(fn(*args))
    times.append(_clock() - start)
  return np.median(np.array(times), axis=0)


def median_seconds(fn, *args, runs):
  """Median wall seconds of `fn(*args)`, after a compiling warm-up call."""
  return float(median_wall_and_cpu(fn, *args, runs=runs)[0])
