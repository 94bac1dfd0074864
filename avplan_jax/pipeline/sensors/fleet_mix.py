"""Mixed fleets: each training scene recorded by one of several sensor profiles.

A fleet is P profiles with proportions w (summing to 1). Scene s of a run is
assigned the profile k with U(s) in [W_{k-1}, W_k), W the cumulative
proportions and

  U(s) = ((offset(seed) + s * 2654435769) mod 2^32) / 2^32,

a Weyl sequence with the golden-ratio step (Knuth's multiplicative hashing) and
a seed-drawn offset. It is a pure function of (scene, seed), and consecutive
scene indices (datasets number their scenes 0..S-1) fill each profile's share
far more evenly than independent draws would: for S scenes the count of
profile k is w_k S within a few scenes (the sequence's discrepancy is
O(log S / S)), whatever S. Every sample of a scene gets its scene's profile.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import sensor_models
from avplan_jax.pipeline.sensors.sensor_params import SensorParams

MAX_PROFILES = 3  # profile_0 .. profile_2 in config.degrade.fleet
_GOLDEN_STEP = np.uint32(2654435769)  # round(2^32 / golden ratio)
_STREAM_ASSIGN = 501


def assignment_offset(seed):
  """() uint32 offset of the Weyl sequence of a run seed."""
  key = jax.random.fold_in(jax.random.key(seed), _STREAM_ASSIGN)
  return jax.random.bits(key, (), jnp.uint32)


def scene_uniform(scene_index, seed):
  """(...) float32 U(s) in [0, 1) of scenes (...) (module docstring)."""
  scene = jnp.asarray(scene_index).astype(jnp.uint32)
  bits = assignment_offset(seed) + scene * _GOLDEN_STEP  # wraps mod 2^32
  # The top 24 bits are exact in float32 (a plain cast would round up to 1.0).
  return (bits >> 8).astype(jnp.float32) / np.float32(2**24)


def assign_profile(scene_index, seed, proportions):
  """(...) int32 profile index of each scene (...).

  Args:
    scene_index: (...) int scene indices.
    seed: () int.
    proportions: (P,) shares of the profiles (non-negative, sum 1).
  """
  weights = jnp.asarray(proportions, jnp.float32)
  cumulative = jnp.cumsum(weights) / jnp.sum(weights)
  index = jnp.searchsorted(
      cumulative, scene_uniform(scene_index, seed), side="right"
  )
  return jnp.minimum(index, weights.shape[0] - 1).astype(jnp.int32)


class Fleet(NamedTuple):
  """A mixed fleet.

  Attributes:
    names: (P,) profile names (configs/sensors), for reports.
    proportions: (P,) shares of the scenes.
    params: `SensorParams` with (P,) float32 leaves, one entry per profile.
  """

  names: tuple
  proportions: tuple
  params: SensorParams

  @classmethod
  def from_config(cls, fleet_config) -> "Fleet | None":
    """The fleet of `config.degrade.fleet`, or None when it has no profile
    (the default: no sensor model, today's pipeline).

    Raises:
      ValueError: names and proportions of different lengths, more than
        `MAX_PROFILES`, shares not summing to 1, or a bad profile field.
    """
    names = tuple(fleet_config.names)
    proportions = tuple(float(p) for p in fleet_config.proportions)
    if not proportions and not names:
      return None
    where = "config.degrade.fleet"
    if len(names) != len(proportions):
      raise ValueError(
          f"{where}: {len(names)} names but {len(proportions)} " "proportions"
      )
    if len(names) > MAX_PROFILES:
      raise ValueError(
          f"{where}: at most {MAX_PROFILES} profiles, got " f"{len(names)}"
      )
    if any(not p >= 0 for p in proportions) or not math.isclose(
        sum(proportions), 1.0, abs_tol=1e-6
    ):
      raise ValueError(
          f"{where}.proportions must be >= 0 and sum to 1, got "
          f"{proportions}"
      )
    profiles = [
        SensorParams.from_config(
            fleet_config[f"profile_{k}"], f"{where}.profile_{k}"
        )
        for k in range(len(names))
    ]
    stacked = SensorParams(*(np.asarray(v, np.float32) for v in zip(*profiles)))
    return cls(names, proportions, stacked)


@jax.jit
def sense_batch(
    samples: structs.Sample, params: SensorParams, proportions, seed
) -> structs.Sample:
  """Each sample seen by the sensor of its scene's profile.

  Args:
    samples: `Sample` batch (B, ...).
    params: `SensorParams` with (P,) leaves (`Fleet.params`).
    proportions: (P,) shares.
    seed: () int keying the assignment and the sensor draws.

  Returns:
    The sensed batch (`sensor_models.sense_sample` per sample).
  """
  profile = assign_profile(samples.scene_index, seed, proportions)  # (B,)
  per_sample = jax.tree.map(lambda table: jnp.asarray(table)[profile], params)
  return sensor_models.sense_sample(samples, per_sample, seed)
