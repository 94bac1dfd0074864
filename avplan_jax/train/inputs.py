"""The on-device input pipeline of a step: degrade -> perturb -> rasterize.

`make_prepare_inputs(config)` returns `prepare_inputs(samples, key, train)`:

  train=True:  degrade (cheaper perception, keyed per track by
               `degrade_seed(config)`) -> the sensor fleet's error models
               (`config.degrade.fleet`, only when it names profiles; each
               scene gets one profile, `pipeline.sensors.fleet_mix`) ->
               Ackermann perturbation of the ego (keyed
               by `key`, one sub-key per sample) -> rasterize.
  train=False: rasterize only: evaluation always sees AV-grade, unperturbed
               input (the key is not used and may be None).

The target is read after perturbation, because perturbing moves the ego frame
and the expert future is re-expressed in it.
"""

from __future__ import annotations

import jax

from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import degrade as degrade_lib
from avplan_jax.pipeline.sensors import fleet_mix
from avplan_jax.pipeline.perturb import perturb as perturb_lib
from avplan_jax.pipeline.raster import rasterize as rasterize_lib
from avplan_jax.train import loss as loss_lib
from avplan_jax.train import step as step_lib

UNPINNED_SEED = -1


def degrade_seed(config) -> int:
  """The seed keying the degradation noise of a run.

  `config.degrade.seed` when pinned (>= 0); at -1 (the default) drawn from the
  run seed's DEGRADE_STREAM, so runs of different `config.seed` (the seeds of a
  sweep) get different noise draws, and a run's draws never change with
  anything but its seed. ValueError names the field for any other value.
  """
  pinned = config.degrade.seed
  if pinned >= 0:
    return int(pinned)
  if pinned != UNPINNED_SEED:
    raise ValueError(
        f"config.degrade.seed must be >= 0 (pinned) or "
        f"{UNPINNED_SEED} (from config.seed), got {pinned!r}"
    )
  key = step_lib.stream_key(config.seed, step_lib.DEGRADE_STREAM)
  return int(jax.random.randint(key, (), 0, 2**31 - 1))


def sense_batch(
    samples: structs.Sample,
    degrade_params: degrade_lib.DegradeParams,
    fleet,
    seed,
) -> structs.Sample:
  """The batch (B, ...) as the run's cheaper perception sees it.

  `config.degrade`'s knobs, then the sensor fleet's error models when `fleet`
  (a `fleet_mix.Fleet`, or None) names profiles. What training applies before
  perturbation, kept in one place so that pictures of the degraded input
  (`plots.raster_image`) show what training saw.
  """
  samples = jax.vmap(degrade_lib.degrade_sample, in_axes=(0, None, None))(
      samples, degrade_params, seed
  )
  if fleet is not None:
    samples = fleet_mix.sense_batch(
        samples, fleet.params, fleet.proportions, seed
    )
  return samples


def make_prepare_inputs(config, degrade: bool = True, mesh=None):
  """`prepare_inputs` for `config.degrade/perturb/raster`.

  Args:
    config: the run config.
    degrade: apply `config.degrade` in training; False for fine-tuning on
      AV-grade data (perturbation still applies: it is augmentation, not
      sensor simulation).
    mesh: the data-parallel mesh the batch is split over, if any: on a CPU
      mesh of several devices, each rasterizes its own part of the batch
      (`rasterize.rasterize_batch`, the same rasters). The perturbation fit
      then runs on each device's share, and can round differently where a
      share is not a whole number of vector widths (see the README).

  Returns:
    prepare_inputs(samples, key, train) -> ((B, H, W, C) rasters,
    `TrajectoryTarget` (B, T)) for a `Sample` batch with leading dim B.
  """
  degrade_params = degrade_lib.DegradeParams.from_config(config.degrade)
  perturb_params = perturb_lib.PerturbParams.from_config(config.perturb)
  # A config written before the field existed ran "lm_autodiff".
  solver = perturb_lib.checked_solver(
      config.perturb.get("solver", perturb_lib.SOLVER_BEFORE_THE_FIELD)
  )
  raster_params = rasterize_lib.RasterParams.from_config(config.raster)
  seed = degrade_seed(config)
  # None without profiles: the pipeline is then exactly what it was before.
  fleet = fleet_mix.Fleet.from_config(config.degrade.fleet)
  # The fits of unperturbed samples are skipped where a lax.cond runs one
  # branch and the batch is on one device (`perturb.perturb_batch`), and the
  # fit costs more than the skip. The same samples either way.
  skip_unperturbed = (
      jax.default_backend() == "cpu"
      and (mesh is None or mesh.size == 1)
      and solver in perturb_lib.WORTH_SKIPPING
  )

  def prepare_inputs(samples: structs.Sample, key, train: bool):
    if train:
      if degrade:
        samples = sense_batch(samples, degrade_params, fleet, seed)
      keys = jax.random.split(key, samples.ego_future_xy.shape[0])
      samples = perturb_lib.perturb_batch(
          samples,
          perturb_params,
          keys,
          solver,
          skip_unperturbed=skip_unperturbed,
      )
    rasters = rasterize_lib.rasterize_batch(samples, raster_params, mesh)
    return rasters, loss_lib.TrajectoryTarget.from_sample(samples)

  return prepare_inputs
