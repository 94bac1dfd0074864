"""Counter-based random numbers: each value is a pure function of its keys.

The simulator draws its per-step randomness (route choices, arrivals, crossing
decisions) from integer keys such as (seed, scene, track, counter) instead of a
stateful generator. A scene's values then do not depend on which other scenes share
its batch or on the order of the calls, so a dataset is the same byte for byte
whatever block size generated it (and a resumed run equals an uninterrupted one).
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 2.0**-53


_SHIFT_1, _SHIFT_2, _SHIFT_3 = np.uint64(30), np.uint64(27), np.uint64(31)


def _mix(h: np.ndarray) -> np.ndarray:
  """The splitmix64 finaliser on uint64 arrays (wraps modulo 2**64)."""
  h = (h ^ (h >> _SHIFT_1)) * _MIX_1
  h = (h ^ (h >> _SHIFT_2)) * _MIX_2
  return h ^ (h >> _SHIFT_3)


def hash_keys(*keys) -> np.ndarray:
  """uint64 hash of integer keys broadcast together: (...) -> (...)."""
  h = None
  with np.errstate(over="ignore"):  # wrapping is the point of the hash
    for key in keys:
      key = np.asarray(key)
      if key.dtype != np.uint64:
        key = key.astype(np.int64).astype(np.uint64)
      # The first key mixes into a zero state: h ^ x = x.
      h = _mix(key + _GOLDEN if h is None else h ^ (key + _GOLDEN))
  return np.asarray(h)


def uniform(*keys) -> np.ndarray:
  """float64 uniform in [0, 1) from integer keys broadcast together: (...)."""
  return (hash_keys(*keys) >> np.uint64(11)).astype(np.float64) * _TO_UNIT


def normal(*keys) -> np.ndarray:
  """float64 standard normal from integer keys (Box-Muller): (...)."""
  u1 = uniform(*keys, 1)
  u2 = uniform(*keys, 2)
  return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)
