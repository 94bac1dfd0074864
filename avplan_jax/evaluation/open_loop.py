"""Open-loop displacement errors: ADE, FDE and the per-step error curve.

Each sample is predicted independently from the logged ego pose (no unrolling).
With e[s, t] = ||p[s, t] - p*[s, t]||_2 the position error of sample s at future
step t, counted only where `ego_future_valid[s, t]` (the future runs past the
scene's end near it):

* ADE: per-sample mean of e over its valid steps, averaged over the samples with
  at least one valid step (the study's "average over all steps" of the
  trajectory error; the mean over t rather than eq. (1)'s sum, as usual).
* FDE: e at each sample's last valid step, averaged over the same samples (the
  one definition training reports too: `train.loss.final_displacement`).
* Step curve: at each t, the mean of e[:, t] over the samples valid at t.
* Pooled ADE ("ade_pooled"): the mean of e over all valid (sample, step)
  pairs, which weights samples near a scene's end less (the training loop's
  validation ADE is this one).

The metrics are exact ratios of sums accumulated over batches (`add_totals`),
also kept per scene for the sweep's intervals (`SceneSums`).
"""

from __future__ import annotations

from typing import Any, Iterable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from avplan_jax.data import structs
from avplan_jax.evaluation import policies
from avplan_jax.train import loss as loss_lib


@flax.struct.dataclass
class OpenLoopTotals:
  """Sums and counts from which the open-loop metrics are read.

  Attributes:
    step_error_sum: (T,) sum of e[:, t] over samples valid at t [m].
    step_count: (T,) number of samples valid at t.
    sample_ade_sum: () sum of per-sample ADEs [m].
    sample_fde_sum: () sum of per-sample FDEs [m].
    num_samples: () samples with at least one valid future step.
  """

  step_error_sum: np.ndarray
  step_count: np.ndarray
  sample_ade_sum: np.ndarray
  sample_fde_sum: np.ndarray
  num_samples: np.ndarray


def displacement_errors(predicted_xy, target_xy):
  """(..., T, 2) predicted and target positions -> (..., T) L2 errors [m]."""
  return jnp.linalg.norm(predicted_xy - target_xy, axis=-1)


def _masked_errors(predicted, target_xy, valid, sample_valid):
  """(B, T) errors zeroed where invalid, and the (B, T) validity used."""
  if sample_valid is not None:
    valid = valid & sample_valid[:, None]
  error = displacement_errors(predicted[..., :2], target_xy)
  return jnp.where(valid, error, 0.0), valid


def sample_errors(predicted, target_xy, valid, sample_valid=None):
  """Per-sample ADE and FDE of one batch.

  Args: as `batch_totals`.

  Returns:
    (ade (B,), fde (B,), counted (B,) bool): a sample is counted if it is valid
    and has at least one valid future step; ADE and FDE are 0 where not.
  """
  error, valid = _masked_errors(predicted, target_xy, valid, sample_valid)
  steps_valid = valid.astype(jnp.float32).sum(-1)
  counted = steps_valid > 0
  ade = error.sum(-1) / jnp.maximum(steps_valid, 1.0)
  final = loss_lib.at_last_valid_step(error, valid)
  return (jnp.where(counted, ade, 0.0), jnp.where(counted, final, 0.0), counted)


def batch_totals(
    predicted, target_xy, valid, sample_valid=None
) -> OpenLoopTotals:
  """Open-loop sums of one batch.

  Args:
    predicted: (B, T, 3) or (B, T, 2) predicted poses/positions [m].
    target_xy: (B, T, 2) expert future positions [m].
    valid: (B, T) bool, `ego_future_valid`.
    sample_valid: optional (B,) bool, false for padding samples.

  Returns:
    `OpenLoopTotals` of the batch (float32).
  """
  error, masked_valid = _masked_errors(
      predicted, target_xy, valid, sample_valid
  )
  ade, fde, counted = sample_errors(predicted, target_xy, valid, sample_valid)
  return OpenLoopTotals(
      step_error_sum=error.sum(0),
      step_count=masked_valid.astype(jnp.float32).sum(0),
      sample_ade_sum=ade.sum(),
      sample_fde_sum=fde.sum(),
      num_samples=counted.astype(jnp.float32).sum(),
  )


class SceneSums:
  """Host-side (float64) ADE / FDE sums and sample counts per scene index.

  The same sums are also kept per validation scene ("per_scene": ADE and FDE
  sums and sample counts by scene index), because the frames of one scene are
  not independent: a sweep's confidence intervals resample scenes, not frames
  (`avplan_jax.sweeps.intervals`).
  """

  def __init__(self):
    self._sums: dict[int, np.ndarray] = {}

  def add(self, scene_index, ade, fde, counted) -> None:
    """Adds one batch: (B,) scene indices, ADEs, FDEs and counted flags."""
    for scene, a, f, c in zip(
        np.asarray(scene_index).tolist(),
        np.asarray(ade),
        np.asarray(fde),
        np.asarray(counted),
    ):
      if c:
        total = self._sums.setdefault(int(scene), np.zeros(3))
        total += (float(a), float(f), 1.0)

  def as_dict(self) -> dict:
    """{"scene_index", "ade_sum", "fde_sum", "num_samples"}: lists by scene index."""
    scenes = sorted(self._sums)
    return {
        "scene_index": scenes,
        "ade_sum": [float(self._sums[s][0]) for s in scenes],
        "fde_sum": [float(self._sums[s][1]) for s in scenes],
        "num_samples": [int(self._sums[s][2]) for s in scenes],
    }


def sample_totals(
    predicted, samples: structs.Sample, sample_valid=None
) -> OpenLoopTotals:
  """`batch_totals` against the expert future of batched samples (B, ...)."""
  return batch_totals(
      predicted, samples.ego_future_xy, samples.ego_future_valid, sample_valid
  )


def zero_totals(future_frames: int) -> OpenLoopTotals:
  """Empty float64 host totals for T = `future_frames`."""
  return OpenLoopTotals(
      step_error_sum=np.zeros(future_frames),
      step_count=np.zeros(future_frames),
      sample_ade_sum=np.float64(0),
      sample_fde_sum=np.float64(0),
      num_samples=np.float64(0),
  )


def add_totals(total: OpenLoopTotals, batch: OpenLoopTotals) -> OpenLoopTotals:
  """Host-side float64 sum of two `OpenLoopTotals`.

  All three are ratios of sums, so they are accumulated over batches exactly:
  each batch yields `OpenLoopTotals` (sums and counts, on device, float32) that
  are added on the host in float64, and the ratios are taken once at the end.
  Samples flagged invalid (the padding of a final partial batch,
  `loader.HostBatch.valid`) and samples with no valid future step contribute
  nothing.
  """
  return jax.tree.map(
      lambda a, b: np.asarray(a, np.float64) + np.asarray(b), total, batch
  )


def open_loop_metrics(totals: OpenLoopTotals) -> dict:
  """Final metrics: "ade", "fde", "ade_pooled", "step_error" and "step_count"
  (T lists), "num_samples".

  Metrics of an empty evaluation are NaN (never a silent 0).
  """
  num = float(totals.num_samples)
  count = np.asarray(totals.step_count, np.float64)
  with np.errstate(invalid="ignore", divide="ignore"):
    step_error = np.where(count > 0, totals.step_error_sum / count, np.nan)
  points = float(count.sum())
  return {
      "ade": float(totals.sample_ade_sum) / num if num else float("nan"),
      "fde": float(totals.sample_fde_sum) / num if num else float("nan"),
      "ade_pooled": (
          float(np.sum(totals.step_error_sum)) / points
          if points
          else float("nan")
      ),
      "step_error": [float(e) for e in step_error],
      "step_count": [int(c) for c in count],
      "num_samples": int(num),
  }


@jax.jit
def _batch_errors(predicted, samples, valid):
  """(`sample_totals`, `sample_errors`) of predictions (B, T, 3)."""
  return (
      sample_totals(predicted, samples, valid),
      sample_errors(
          predicted, samples.ego_future_xy, samples.ego_future_valid, valid
      ),
  )


def evaluate_open_loop(
    policy,
    batches: Iterable[tuple[structs.Sample, Any]],
    num_batches: int | None = None,
) -> dict:
  """Runs `policy` on every batch and returns `open_loop_metrics`.

  Args:
    policy: batched samples (B, ...) -> (B, T, 3) (see `policies`).
    batches: iterable of (samples (B, ...), sample_valid (B,) bool) pairs, e.g.
      the `loader.HostBatch`es of an evaluation loader (equal shapes keep one
      compilation).
    num_batches: length for the progress bar, if the iterable has none.

  Returns:
    The metrics dict of `open_loop_metrics`, plus "per_scene"
    (`SceneSums.as_dict`: the ADE / FDE sums and sample counts of each scene).
  """

  policy = policies.as_pytree(policy)
  total = None
  per_scene = SceneSums()
  for samples, sample_valid in tqdm.tqdm(
      batches, total=num_batches, desc="open loop", unit="batch"
  ):
    # The policy's compilation is `apply_policy`'s, shared with the
    # pictures' open-loop figure (the same batch shape).
    predicted = policies.apply_policy(policy, samples)
    batch, (ade, fde, counted) = jax.device_get(
        _batch_errors(predicted, samples, np.asarray(sample_valid, bool))
    )
    if total is None:
      total = zero_totals(batch.step_count.shape[-1])
    total = add_totals(total, batch)
    per_scene.add(samples.scene_index, ade, fde, counted)
  if total is None:
    raise ValueError("evaluate_open_loop: the validation set yielded no batch")
  return {**open_loop_metrics(total), "per_scene": per_scene.as_dict()}
