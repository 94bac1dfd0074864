"""Column-window scans that stop at the widest shape a sample has.

Every shape of a kind is evaluated on a window of K columns from its leftmost
one, K fixed by the widest shape the kind may hold (`RasterParams`' extents).
Real shapes are mostly far narrower: this project's lane quads are under 4 m
wide where the window holds 8 m, its boundary segments ~2 m where it holds
4 m. A column right of every shape gives only dropped entries, so here the
scan skips the work of the columns no drawn shape of the batch reaches
(`lax.cond` per column) and gives dropped entries for them instead: the same
coverage, to the bit, for a fraction of the work. That pays where samples are
rasterized one at a time (`rasterize_batch` on CPU); under `vmap` a
`lax.cond` evaluates both branches, so callers pass `fitted=False` there.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp


def columns_needed(last_offset, can_draw, num_columns: int):
  """() int32 window columns that can hold an entry of a drawn shape.

  Args:
    last_offset: (...) float32 per shape, the largest column offset k (from
      its window's first column) at which it can have an entry.
    can_draw: (...) bool, the shapes whose entries can draw.
    num_columns: static K, the window's full width.

  Returns:
    floor(max last_offset) + 2 over the shapes that draw, clipped to [0, K]:
    one column more than the bound asks, so that float rounding of the
    offsets (far below a column) never drops a column with entries; 0 when
    none draws, K where an offset is NaN.
  """
  largest = jnp.max(jnp.where(can_draw, last_offset, -jnp.inf), initial=-2.0)
  largest = jnp.where(jnp.isnan(largest), jnp.inf, largest)
  needed = jnp.clip(jnp.floor(largest) + 2.0, 0.0, float(num_columns))
  return needed.astype(jnp.int32)


def dropped_entries(like, shapes, dropped: Sequence[int]):
  """Entries that draw nothing, for the skipped branch of a `lax.cond`.

  Args:
    like: a traced array of the evaluated branch's operands. The entries are
      filled "like" it: under `shard_map` it varies per device, as the
      evaluated branch's entries do, and a constant would not type-check.
    shapes: the evaluated branch's outputs (`jax.eval_shape`).
    dropped: per output, the value of an entry that draws nothing.

  Returns:
    A tuple of arrays of `shapes`, each filled with its `dropped` value.
  """
  return tuple(
      jax.lax.full_like(like, fill, out.dtype, out.shape)
      for out, fill in zip(shapes, dropped)
  )


def scan_window(
    column_entries: Callable,
    num_columns: int,
    needed,
    dropped: Sequence[int],
):
  """Entries of window columns k = 0 .. K - 1, stacked: (K, ...) per output.

  Args:
    column_entries: k () int32 -> tuple of int32 entry arrays of column k.
    num_columns: static K.
    needed: () int32 from `columns_needed`: columns k >= needed give
      `dropped` entries without evaluating `column_entries`; None evaluates
      every column.
    dropped: per output of `column_entries`, the value of an entry that draws
      nothing (e.g. H * W * C for an index into the image).

  Returns:
    The outputs of `column_entries`, each stacked over the K columns.
  """
  columns = jnp.arange(num_columns, dtype=jnp.int32)
  if needed is None:
    evaluate = column_entries
  else:
    shapes = jax.eval_shape(column_entries, columns[0])

    def evaluate(k):
      return jax.lax.cond(
          k < needed,
          lambda _: tuple(column_entries(k)),
          lambda like: dropped_entries(like, shapes, dropped),
          needed,
      )

  # A scan, not one (K, ...) expression: see `raster_centre_runs._scan_columns`.
  _, stacked = jax.lax.scan(
      lambda carry, k: (carry, evaluate(k)), None, columns
  )
  return stacked
