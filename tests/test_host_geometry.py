"""Tests of `host_geometry.length_np`: the same bits as np.linalg.norm."""

import numpy as np
import pytest

from avplan_jax import host_geometry


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("shape", [(7, 2), (3, 5, 2), (2,)])
def test_length_np_is_bitwise_linalg_norm(dtype, shape):
  vectors = np.random.default_rng(0).standard_normal(shape).astype(dtype) * 1e3
  got = host_geometry.length_np(vectors)
  want = np.linalg.norm(vectors, axis=-1)
  assert got.dtype == want.dtype and got.shape == want.shape
  assert got.tobytes() == want.tobytes()


def test_length_np_values():
  np.testing.assert_array_equal(
      host_geometry.length_np(np.array([[3.0, 4.0], [0.0, 0.0], [-5.0, 12.0]])),
      [5.0, 0.0, 13.0],
  )
