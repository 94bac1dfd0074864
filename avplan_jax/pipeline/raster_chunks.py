"""Shape batches evaluated chunk by chunk, skipping the chunks of padding.

Samples have fixed slots (agents, lane chunks), and on real data many of them
are padding that draws nothing, yet costs as much as a shape that does. Here
the shapes that draw (channel in [0, C)) move to the front, keeping their
order, the batch is cut into chunks, and a chunk in which none draws is not
evaluated (`lax.cond`): its entries are all "dropped". The coverage is the
same to the bit: padding gives only dropped entries, and integer sums do not
depend on the order. It pays on CPU, where `rasterize_batch` loops over
samples; under `vmap` a `lax.cond` evaluates both branches.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp

from avplan_jax.pipeline import raster_scanline
from avplan_jax.pipeline import raster_windows


def skipping_padding(
    evaluate: Callable,
    shapes,
    num_channels: int,
    dropped: Sequence[int],
    num_chunks: int,
):
  """`evaluate(shapes)`, concatenated over chunks, padding chunks skipped.

  Args:
    evaluate: shapes (S',) -> tuple of flat int32 entry arrays, each of a
      length proportional to S' (e.g. `raster_scanline.rectangle_differences`
      or `raster_centre_runs.polygon_runs` with their static arguments bound).
    shapes: `Rectangles` or `Polygons` (...); padding has a channel outside
      [0, num_channels).
    num_channels: static C.
    dropped: per output of `evaluate`, the value of an entry that draws
      nothing (e.g. H * W * C for an index into the image).
    num_chunks: static; 1 evaluates `shapes` as they are.

  Returns:
    The outputs of `evaluate`, each the chunks' entries concatenated.
  """
  if num_chunks == 1:
    return evaluate(shapes)
  flat = raster_scanline.one_shape_axis(shapes)
  count = flat.channel.shape[0]
  chunk = -(-count // num_chunks)
  draws = (flat.channel >= 0) & (flat.channel < num_channels)
  order = jnp.argsort(~draws, stable=True)
  padding = chunk * num_chunks - count  # to whole chunks, of shapes not drawn
  flat = type(flat)(
      *(
          jnp.concatenate(
              [x[order], jnp.zeros((padding,) + x.shape[1:], x.dtype)]
          )
          for x in flat
      )
  )
  flat = flat._replace(channel=flat.channel.at[count:].set(-1))
  drawn = jnp.sum(draws)
  parts = [
      type(flat)(*(x[j * chunk : (j + 1) * chunk] for x in flat))
      for j in range(num_chunks)
  ]
  shapes_out = jax.eval_shape(evaluate, parts[0])

  def skipped(part):
    return raster_windows.dropped_entries(part.channel, shapes_out, dropped)

  def evaluated(part):
    return tuple(evaluate(part))

  # Chunk j holds a drawn shape exactly when more than j * chunk draw.
  outputs = [
      jax.lax.cond(drawn > j * chunk, evaluated, skipped, part)
      for j, part in enumerate(parts)
  ]
  return tuple(jnp.concatenate(pieces) for pieces in zip(*outputs))
