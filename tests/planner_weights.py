"""Random planner weights drawn on the host, for evaluation tests.

Compiling a model's initialiser costs CPU seconds per test; evaluation tests only
need *some* fixed weights of the right shapes.
"""

import jax
import numpy as np

from avplan_jax.train import state as state_lib


def random_variables(model, raster_shape, seed=0):
  """{"params", "batch_stats"} of `model` for rasters (B, H, W, C).

  Every array is N(0, 0.1^2), except BatchNorm variances, which are 1. Only the
  shapes are traced (`jax.eval_shape`), nothing is compiled.
  """
  shapes = jax.eval_shape(
      lambda: state_lib.init_variables(model, jax.random.key(0), raster_shape)
  )
  rng = np.random.default_rng(seed)

  def draw(path, leaf):
    if jax.tree_util.keystr(path).endswith("['var']"):
      return np.ones(leaf.shape, leaf.dtype)
    return (0.1 * rng.standard_normal(leaf.shape)).astype(leaf.dtype)

  return jax.tree_util.tree_map_with_path(draw, shapes)
