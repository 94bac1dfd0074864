r"""How drivable perturbed targets are: lateral acceleration, acceleration, jerk.

  python -m experiments.make_synthetic --hours 0.05 --out /tmp/synth --seed 0
  python -m benchmarks.bench_perturb_kinematics --data /tmp/synth

Cuts dataset samples (ego frame = logged pose) from the scenes of an L5-layout
dataset, keeps those whose expert moves (>= `--min_speed`) and has a full future,
perturbs `--samples` of them with p = 1 and the base config's `perturb` section,
and prints percentiles over all target steps of

* lateral acceleration |v^2 kappa| = (s / dt) |turn / dt| of each step's arc
  (and its largest value per target),
* longitudinal acceleration |dv / dt| between consecutive steps,
* jerk |d^2 v / dt^2| within the target (from its second step on, so the
  figure does not depend on how the expert's start acceleration is estimated),

for the perturbed targets and, for reference, for the expert's own futures.
"""

from __future__ import annotations

from absl import flags
import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.data import datasets
from avplan_jax.data import samples as samples_lib
from avplan_jax.pipeline.perturb import ackermann
from avplan_jax.pipeline.perturb import perturb
from benchmarks import flag_args
from configs import base

DT = ackermann.STEP_S


def target_kinematics(xy, yaw, start_speed):
  """Per-step kinematics of (N, T, 2), (N, T) targets leaving the origin.

  Returns (N, T) |lateral acceleration|, (N, T) |acceleration| (the first from
  `start_speed` (N,)) and (N, T - 2) |jerk| [m/s^2, m/s^2, m/s^3].
  """
  origin = jnp.zeros(xy.shape[:-2] + (1,), xy.dtype)
  path_xy = jnp.concatenate([jnp.zeros_like(xy[..., :1, :]), xy], axis=-2)
  path_yaw = jnp.concatenate([origin, yaw], axis=-1)
  length, curvature = ackermann.step_arcs(path_xy, path_yaw)
  speed = length / DT
  lateral = jnp.abs(speed**2 * curvature)
  accel = (
      jnp.diff(jnp.concatenate([start_speed[:, None], speed], -1), axis=-1) / DT
  )
  jerk = jnp.diff(accel[:, 1:], axis=-1) / DT
  return (
      np.asarray(lateral),
      np.abs(np.asarray(accel)),
      np.abs(np.asarray(jerk)),
  )


def dataset_samples(path, config, frame_stride, min_speed):
  """Moving, full-future samples of every scene, concatenated on the host."""
  source = datasets.open_scene_source(path, config)
  shape = samples_lib.SampleShape.from_config(config.data)
  kept = []
  for index in range(source.num_scenes):
    scene = source.read_scene(index)
    frames = np.arange(0, int(scene.num_frames), frame_stride)
    batch = jax.device_get(
        samples_lib.samples_at_frames(
            jax.tree.map(jnp.asarray, scene), jnp.asarray(frames), shape
        )
    )
    speed = perturb.expert_start_motion(batch)[0]
    keep = (
        np.asarray(batch.ego_future_valid).all(-1)
        & np.asarray(batch.ego_history_valid[:, 1])
        & (np.asarray(speed) >= min_speed)
    )
    kept.append(jax.tree.map(lambda x, k=keep: np.asarray(x)[k], batch))
  return jax.tree.map(lambda *x: np.concatenate(x), *kept)


def _percentiles(name, values, over):
  values = np.asarray(values).ravel()
  p50, p95, p99 = np.percentile(values, [50, 95, 99])
  over_text = ", ".join(
      f"> {o:g}: {100 * np.mean(values > o):5.1f} %" for o in over
  )
  print(
      f"  {name:<22} p50 {p50:7.2f}  p95 {p95:7.2f}  p99 {p99:7.2f}  "
      f"max {values.max():7.2f}   {over_text}"
  )


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_string("data", None, "L5-layout dataset folder", required=True)
  flags.DEFINE_integer("samples", 4096, "samples perturbed")
  flags.DEFINE_integer("frame_stride", 1, "keep frames 0, k, 2k, ...")
  flags.DEFINE_float(
      "min_speed", 0.5, "keep samples whose expert moves at least this [m/s]"
  )
  flags.DEFINE_integer("seed", 0, "sample choice and perturbation seed")


def main(args):
  config = base.get_config()
  with config.unlocked():  # fewer slots: the perturbation does not look at them
    config.data.max_agents = 8
    config.data.max_lanes = 8
  pool = dataset_samples(args.data, config, args.frame_stride, args.min_speed)
  count = min(args.samples, pool.scene_index.shape[0])
  rng = np.random.default_rng(args.seed)
  pick = rng.choice(pool.scene_index.shape[0], count, replace=False)
  batch = jax.tree.map(lambda x: jnp.asarray(x[pick]), pool)
  params = perturb.PerturbParams.from_config(config.perturb)._replace(
      probability=1.0
  )
  out = perturb.perturb_sample(
      batch, params, jax.random.key(args.seed), solver=config.perturb.solver
  )
  speed = perturb.expert_start_motion(batch)[0]

  print(
      f"{count} samples of {args.data} (expert >= {args.min_speed} m/s, full "
      f"future), p = 1, solver {config.perturb.solver}, {params}"
  )
  for title, sample in (("perturbed targets", out), ("expert futures", batch)):
    lateral, accel, jerk = target_kinematics(
        sample.ego_future_xy, sample.ego_future_yaw, speed
    )
    print(f"{title} ({lateral.size} steps):")
    # Thresholds a little above the default bounds (4, 3, 5), so that values
    # at a bound up to float rounding are not counted as beyond it.
    _percentiles("|lateral acc| [m/s^2]", lateral, (4.05, 8))
    _percentiles("  max per target", lateral.max(-1), (4.05, 8))
    _percentiles("|acceleration| [m/s^2]", accel, (3.05,))
    _percentiles("|jerk| [m/s^3]", jerk, (5.05, 10))


if __name__ == "__main__":
  flag_args.run(define_flags, main)
