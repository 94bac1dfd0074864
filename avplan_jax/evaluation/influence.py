"""Agent influence: how much the plan changes when the planner cannot see an agent.

For a sample with prediction p (T, 3) and each agent slot a, the slot is removed
entirely (`masking.mask_agent`: invalid everywhere, zeroed, as if it were padding)
and the planner predicts p_a. The influence of a is

  influence_a = || p_xy - p_a_xy ||_2,

the L2 norm of the flattened (T, 2) position difference, i.e.
sqrt(sum_t |p_t - p_a,t|^2) over all T predicted steps (both predictions exist
for every step, so no future mask applies; yaw is left out, as it has another
unit). An agent is very influential if influence > `very_influential` (0.1) and
slightly influential if it lies in (`slightly_influential`, `very_influential`]
((0.01, 0.1]), as in the study.

Where the influential agents are (distance and bearing bins, the study's
proportions per bin): `influence_counts`.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import masking

SECTORS = ("front", "side", "back")


class InfluenceParams(NamedTuple):
  """Static settings of the influence analysis (values: `config.eval`, the one
  place that states them; `from_config`).

  Attributes:
    very_influential: influence threshold of "very influential".
    slightly_influential: lower threshold of "slightly influential".
    distance_bin_m: width of the distance bins [m].
    max_distance_m: the last bin holds every distance >= this [m].
    bearing_bin_deg: width of the bearing bins over [-180, 180) deg.
    front_half_angle_deg: |bearing| below this is the "front" sector, above
      180 - this the "back" sector, the rest "side".
    slots_per_call: agent slots masked per policy call (memory vs speed; 0 = all
      slots in one call).
  """

  very_influential: float
  slightly_influential: float
  distance_bin_m: float
  max_distance_m: float
  bearing_bin_deg: float
  front_half_angle_deg: float
  slots_per_call: int

  @classmethod
  def from_config(cls, eval_config) -> "InfluenceParams":
    params = cls(
        very_influential=eval_config.very_influential,
        slightly_influential=eval_config.slightly_influential,
        distance_bin_m=eval_config.influence_distance_bin_m,
        max_distance_m=eval_config.influence_max_distance_m,
        bearing_bin_deg=eval_config.influence_bearing_bin_deg,
        front_half_angle_deg=eval_config.influence_front_half_angle_deg,
        slots_per_call=eval_config.influence_slots_per_call,
    )
    if not 0 <= params.slightly_influential < params.very_influential:
      raise ValueError(
          "config.eval.slightly_influential must lie in [0, very_influential), "
          f"got {params.slightly_influential} and {params.very_influential}"
      )
    if not (
        params.distance_bin_m > 0
        and params.max_distance_m >= params.distance_bin_m
    ):
      raise ValueError(
          f"config.eval.influence_distance_bin_m={params.distance_bin_m} must be "
          f"> 0 and <= influence_max_distance_m={params.max_distance_m}"
      )
    if not (
        0 < params.bearing_bin_deg <= 360
        and (360.0 / params.bearing_bin_deg).is_integer()
    ):
      raise ValueError(
          f"config.eval.influence_bearing_bin_deg={params.bearing_bin_deg} must "
          "divide 360"
      )
    if not 0 < params.front_half_angle_deg < 90:
      raise ValueError(
          "config.eval.influence_front_half_angle_deg="
          f"{params.front_half_angle_deg} must lie in (0, 90)"
      )
    return params

  @property
  def num_distance_bins(self) -> int:
    return int(math.ceil(self.max_distance_m / self.distance_bin_m)) + 1

  @property
  def num_bearing_bins(self) -> int:
    return int(round(360.0 / self.bearing_bin_deg))

  def distance_edges(self) -> list[float]:
    """Lower edges [m] of the distance bins (the last bin is open-ended)."""
    return [i * self.distance_bin_m for i in range(self.num_distance_bins)]

  def bearing_edges_deg(self) -> list[float]:
    """Lower edges [deg] of the bearing bins, from -180."""
    return [
        -180.0 + i * self.bearing_bin_deg for i in range(self.num_bearing_bins)
    ]


def prediction_shift(predicted, counterfactual):
  """L2 norm of the flattened position difference: (..., T, 3) x2 -> (...)."""
  delta = predicted[..., :2] - counterfactual[..., :2]
  return jnp.sqrt(jnp.sum(delta * delta, axis=(-2, -1)))


def agent_influence(
    policy: Callable, samples: structs.Sample, slots_per_call: int = 0
):
  """Influence of every agent slot of every sample.

  The unmasked prediction is made by the same mapped policy calls as the masked
  ones (as slot N, which masks nothing; all calls have one batch size), so a
  policy whose input does not change when a slot is removed (an agent outside
  the raster) gets bitwise the same output: influence exactly 0.

  Args:
    policy: batched samples (B, ...) -> (B, T, 3).
    samples: `Sample` batched over B, N agent slots.
    slots_per_call: static; slots masked per policy call (0 = all N + 1 at
      once, i.e. one call on B * (N + 1) samples).

  Returns:
    (B, N) influence; 0 for empty slots.
  """
  num_slots = samples.agent_track_id.shape[-1]

  def without_slot(slot):
    return policy(masking.mask_agent(samples, slot))  # (B, T, 3)

  # Slot N masks nothing; repeating it fills the last chunk, so that every
  # policy call has the same batch size.
  chunk = slots_per_call or num_slots + 1
  num_calls = -(-(num_slots + 1) // chunk)
  slots = jnp.minimum(jnp.arange(num_calls * chunk), num_slots)
  predictions = jax.lax.map(without_slot, slots, batch_size=chunk)
  unmasked = predictions[num_slots][None]
  influence = prediction_shift(unmasked, predictions[:num_slots]).T  # (B, N)
  return jnp.where(samples.agent_exists, influence, 0.0)


def agent_position(samples: structs.Sample):
  """(..., N, 2) ego-frame position of each agent at its latest observation."""
  latest = jnp.argmax(samples.agent_valid, axis=-1)  # frames ago, 0 first
  return jnp.take_along_axis(samples.agent_xy, latest[..., None, None], -2)[
      ..., 0, :
  ]


def agent_polar(samples: structs.Sample):
  """Distance [m] (..., N) and bearing [rad] (..., N) of each agent from the ego."""
  xy = agent_position(samples)
  return jnp.linalg.norm(xy, axis=-1), jnp.arctan2(xy[..., 1], xy[..., 0])


def bearing_sector(bearing, front_half_angle_deg: float):
  """(...) int32 index into `SECTORS` of bearings (...) [rad]."""
  absolute = jnp.abs(jnp.degrees(bearing))
  return jnp.where(
      absolute < front_half_angle_deg,
      0,
      jnp.where(absolute > 180.0 - front_half_angle_deg, 2, 1),
  ).astype(jnp.int32)


@flax.struct.dataclass
class InfluenceCounts:
  """Agent counts per bin: present / very / slightly influential.

  Attributes:
    distance: (3, D) counts per distance bin (rows: all, very, slightly).
    bearing: (3, K) counts per bearing bin.
    sector: (3, 3) counts per `SECTORS` entry.
    influence_sum: () sum of influences over the present agents.
  """

  distance: np.ndarray
  bearing: np.ndarray
  sector: np.ndarray
  influence_sum: np.ndarray


def _binned_counts(bin_index, num_bins, rows):
  """(3, num_bins) sums of the (3, ...) 0/1 `rows` per bin of `bin_index` (...)."""
  one_hot = jax.nn.one_hot(bin_index.reshape(-1), num_bins, dtype=jnp.float32)
  return rows.reshape(rows.shape[0], -1) @ one_hot


def influence_counts(
    influence,
    samples: structs.Sample,
    params: InfluenceParams,
    sample_valid=None,
) -> InfluenceCounts:
  """Binned counts of one batch.

  Where the influential agents are: each agent's position at its latest
  observation in the history window, in the ego frame of the current frame,
  gives a distance [m] to the ego centre and a bearing [rad] (0 = straight
  ahead, + to the left). Histograms over distance bins and bearing bins count
  all agents present in a sample (`Sample.agent_exists`) and the influential
  ones among them; the study plots their ratio, the proportion of influential
  agents per bin.

  Args:
    influence: (B, N) from `agent_influence`.
    samples: the `Sample` batch (B, ...) it was computed on.
    params: static thresholds and bins.
    sample_valid: optional (B,) bool, false for padding samples (not counted).

  Returns:
    `InfluenceCounts` (float32 sums) of the batch.
  """
  present = samples.agent_exists
  if sample_valid is not None:
    present = present & sample_valid[:, None]
  very = present & (influence > params.very_influential)
  slightly = (
      present
      & (influence > params.slightly_influential)
      & (influence <= params.very_influential)
  )
  rows = jnp.stack([present, very, slightly]).astype(jnp.float32)  # (3, B, N)
  distance, bearing = agent_polar(samples)
  distance_bin = jnp.clip(
      jnp.floor(distance / params.distance_bin_m),
      0,
      params.num_distance_bins - 1,
  ).astype(jnp.int32)
  bearing_bin = jnp.clip(
      jnp.floor((jnp.degrees(bearing) + 180.0) / params.bearing_bin_deg),
      0,
      params.num_bearing_bins - 1,
  ).astype(jnp.int32)
  return InfluenceCounts(
      distance=_binned_counts(distance_bin, params.num_distance_bins, rows),
      bearing=_binned_counts(bearing_bin, params.num_bearing_bins, rows),
      sector=_binned_counts(
          bearing_sector(bearing, params.front_half_angle_deg),
          len(SECTORS),
          rows,
      ),
      influence_sum=jnp.where(present, influence, 0.0).sum(),
  )


def zero_counts(params: InfluenceParams) -> InfluenceCounts:
  """Empty float64 host counts for `params`' bins."""
  return InfluenceCounts(
      distance=np.zeros((3, params.num_distance_bins)),
      bearing=np.zeros((3, params.num_bearing_bins)),
      sector=np.zeros((3, len(SECTORS))),
      influence_sum=np.float64(0),
  )


def add_counts(
    total: InfluenceCounts, batch: InfluenceCounts
) -> InfluenceCounts:
  """Host-side float64 sum of two `InfluenceCounts`."""
  return jax.tree.map(
      lambda a, b: np.asarray(a, np.float64) + np.asarray(b), total, batch
  )


def _fractions(counts):
  """(3, K) counts -> (very, slightly) fractions per bin (NaN where empty)."""
  with np.errstate(invalid="ignore", divide="ignore"):
    all_agents = counts[0]
    return [
        np.where(all_agents > 0, counts[row] / all_agents, np.nan).tolist()
        for row in (1, 2)
    ]


def influence_metrics(counts: InfluenceCounts, params: InfluenceParams) -> dict:
  """Histograms and proportions of influential agents (host dict, JSON-ready)."""

  def histogram(table, edges):
    very_fraction, slightly_fraction = _fractions(np.asarray(table))
    return {
        "edges": edges,
        "agents": np.asarray(table[0]).astype(int).tolist(),
        "very": np.asarray(table[1]).astype(int).tolist(),
        "slightly": np.asarray(table[2]).astype(int).tolist(),
        "very_fraction": very_fraction,
        "slightly_fraction": slightly_fraction,
    }

  total = float(counts.distance[0].sum())
  return {
      "num_agents": int(total),
      "very_influential": int(counts.distance[1].sum()),
      "slightly_influential": int(counts.distance[2].sum()),
      "mean_influence": float(counts.influence_sum) / total
      if total
      else float("nan"),
      "by_distance": histogram(counts.distance, params.distance_edges()),
      "by_bearing": histogram(counts.bearing, params.bearing_edges_deg()),
      "by_sector": histogram(counts.sector, list(SECTORS)),
  }


def _top_examples(examples, samples, sample_valid, values, keep: int):
  """The `keep` (score, sample, influence) with the largest max influence."""
  values = np.asarray(values)
  for i in np.flatnonzero(np.asarray(sample_valid)):
    examples.append(
        (
            float(values[i].max(initial=0.0)),
            jax.tree.map(lambda x, i=i: np.asarray(x)[i], samples),
            values[i],
        )
    )
  return sorted(examples, key=lambda e: -e[0])[:keep]


def evaluate_influence(
    policy: Callable,
    batches: Iterable[tuple[structs.Sample, Any]],
    params: InfluenceParams,
    num_batches: int | None = None,
    num_examples: int = 0,
):
  """Influence histograms over every batch.

  Args:
    policy: batched samples (B, ...) -> (B, T, 3).
    batches: (samples (B, ...), sample_valid (B,) bool) pairs, e.g. evaluation
      `loader.HostBatch`es of AV-grade samples (equal shapes).
    params: thresholds, bins and slots per call.
    num_batches: length for the progress bar, if the iterable has none.
    num_examples: how many of the most influenced samples to return.

  Returns:
    (`influence_metrics` dict, examples): examples are up to `num_examples`
    (unbatched host `Sample`, (N,) influence) pairs, largest max influence first.
  """

  @jax.jit
  def step(samples, sample_valid):
    values = agent_influence(policy, samples, params.slots_per_call)
    return values, influence_counts(values, samples, params, sample_valid)

  total = zero_counts(params)
  examples = []
  seen = 0
  for samples, sample_valid in tqdm.tqdm(
      batches, total=num_batches, desc="influence", unit="batch"
  ):
    sample_valid = np.asarray(sample_valid, bool)
    values, counts = jax.device_get(step(samples, sample_valid))
    total = add_counts(total, counts)
    if num_examples:
      examples = _top_examples(
          examples, samples, sample_valid, values, num_examples
      )
    seen += 1
  if not seen:
    raise ValueError("evaluate_influence: the validation set yielded no batch")
  return influence_metrics(total, params), [(e[1], e[2]) for e in examples]
