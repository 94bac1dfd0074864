r"""How far the rejoin fit is from converged, by iteration count and solver.

  python -m benchmarks.bench_fit_convergence [--batch 512] [--reference 128]

The perturbation's rejoin fit (`ackermann.fit_rejoining`) runs a fixed number of
Levenberg-Marquardt iterations (`ackermann.ITERATIONS`). On the perturbed
targets of `bench_degrade_perturb.make_batch` (p = 1, so every sample is
fitted), for each solver of `perturb.SOLVERS` and each iteration count, this
prints how far the fitted poses lie from the "lm_autodiff" fit at
`--reference` iterations (position, and heading as 2 m of arc: max, 99th and
90th percentile and median over samples of the largest deviation of a sample's
12 poses), and the fit's time per batch. A fit that had converged would not
move with more iterations; the gap says what fewer iterations would trade, and
how far the study's fits were from the least-squares optimum.
"""

from __future__ import annotations

from absl import flags
import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax import geometry
from avplan_jax.pipeline.perturb import ackermann
from avplan_jax.pipeline.perturb import perturb
from benchmarks import bench_degrade_perturb
from benchmarks import flag_args
from benchmarks import timing

ITERATION_COUNTS = (4, 6, 8, 16, 32, 64)
# The full fit (every step's controls) that the others are compared with.
REFERENCE_SOLVER = "lm_autodiff"


def fit_inputs(samples, key, params: perturb.PerturbParams):
  """The rejoin fit's arguments for a batch (B, ...): what `perturb` fits."""

  def one(sample, key):
    moved, speed, curvature, acceleration = perturb.rejoin_problem(
        sample, params, key
    )
    return (
        moved.ego_future_xy,
        moved.ego_future_yaw,
        moved.ego_future_valid,
        speed,
        curvature,
        acceleration,
    )

  keys = jax.random.split(key, samples.ego_pose.shape[0])
  return jax.jit(jax.vmap(one))(samples, keys)


def make_fit(solver: str, iterations: int, limits):
  """Jitted `fit_inputs` tuple -> (B, T, 3) poses of `solver` after
  `iterations` iterations."""

  def fit(xy, yaw, valid, speed, curvature, acceleration):
    poses, _ = perturb.SOLVERS[solver](
        xy, yaw, valid, speed, curvature, limits, acceleration, iterations
    )
    return poses

  return jax.jit(fit)


def deviation(poses, reference):
  """(B,) largest distance of a sample's poses from the reference [m]."""
  xy = jnp.linalg.norm(poses[..., :2] - reference[..., :2], axis=-1)
  yaw = 2.0 * jnp.abs(geometry.wrap_angle(poses[..., 2] - reference[..., 2]))
  return np.asarray(jnp.maximum(xy, yaw).max(axis=-1))


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_integer("batch", 512, "perturbed targets fitted")
  flags.DEFINE_integer("reference", 128, "iterations of the reference fit")
  flags.DEFINE_integer("runs", 3, "timed calls (median) per fit")


def main(args):
  params = perturb.PerturbParams(probability=1.0)
  samples = jax.device_put(bench_degrade_perturb.make_batch(args.batch, seed=3))
  inputs = fit_inputs(samples, jax.random.key(7), params)
  reference = make_fit(REFERENCE_SOLVER, args.reference, params.limits)(*inputs)
  print(
      f"{args.batch} perturbed targets; deviation [m] from "
      f"{REFERENCE_SOLVER} at {args.reference} iterations (position, "
      "or heading as 2 m of arc), over samples; default "
      f"{ackermann.ITERATIONS} iterations"
  )
  for solver in perturb.SOLVERS:
    for iterations in ITERATION_COUNTS:
      fit = make_fit(solver, iterations, params.limits)
      gap = deviation(fit(*inputs), reference)
      seconds = timing.median_seconds(fit, *inputs, runs=args.runs)
      print(
          f"{solver:>12} {iterations:4d} it: max {gap.max():.3f}, p99 "
          f"{np.quantile(gap, 0.99):.3f}, p90 {np.quantile(gap, 0.9):.4f}, "
          f"median {np.median(gap):.5f}; {args.batch / seconds:8.0f} fits/s"
      )


if __name__ == "__main__":
  flag_args.run(define_flags, main)
