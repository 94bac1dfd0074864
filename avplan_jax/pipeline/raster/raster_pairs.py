"""Exact-coverage entries of edges on only the pixel columns each one crosses.

`raster_scanline` can evaluate every edge of a shape on a window of K columns
from the shape's leftmost one, K set by the widest shape of its kind; most of
those (edge, column) pairs give only dropped entries (91 % of the map's on the
benchmark's samples), and a shape wider than its window is cut. Here the
pairs are listed compactly instead, for the boxes and the map alike: edge e
owns the pairs offsets[e] .. offsets[e + 1] - 1, one per column it crosses
inside the image, and a loop evaluates them a fixed-size chunk at a time, as
many chunks as the sample needs, adding each chunk's entries to the image it
carries. The entries of a pair are those of `raster_scanline.column_entries`,
so the coverage is that of the windows, to the bit, for shapes that fit their
windows; no shape is cut here.

It stays one jitted function on any backend: under `vmap` the loop runs as
many chunks as the batch's busiest sample needs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from avplan_jax.pipeline.raster import raster_scanline

# (edge, column) pairs per loop step: ~20 k per benchmark sample (boxes, map).
PAIRS_PER_STEP = 2048


def concatenated(edge_sets) -> raster_scanline.Edges:
  """`Edges` of any shapes, flattened to (E,) and concatenated in order."""
  flat = [
      type(edges)(
          *(x.reshape((-1,) + x.shape[edges.weight.ndim :]) for x in edges)
      )
      for edges in edge_sets
  ]
  return type(flat[0])(*(jnp.concatenate(parts) for parts in zip(*flat)))


def edge_columns(edges: raster_scanline.Edges, raster_size: tuple[int, int]):
  """First column and number of columns with entries, per edge (E,) int32.

  Pixel column c spans u in [c, c + 1] (pixel-edge coordinates): an edge over
  [u_left, u_right] has entries at most in columns floor(u_left) ..
  floor(u_right) within [0, W) (one more than it needs where u_right is a
  whole number: that column gives dropped entries). Edges that draw nothing,
  and edges wholly below the image (rows >= H are dropped), get none.
  """
  width, height = raster_size

  def column(u):
    # The clip keeps far-away (or non-finite) ends within int32.
    return jnp.floor(jnp.clip(u, -1.0, width + 1.0)).astype(jnp.int32)

  first = jnp.maximum(column(edges.left[:, 0]), 0)
  last = jnp.minimum(column(edges.right[:, 0]), width - 1)
  top = jnp.minimum(edges.left[:, 1], edges.right[:, 1])
  draws = (edges.weight != 0) & (top < height)
  count = jnp.where(draws, jnp.maximum(last - first + 1, 0), 0)
  return first, count


def add_edge_entries(
    image,
    edges: raster_scanline.Edges,
    raster_size: tuple[int, int],
    num_channels: int,
    pairs_per_step: int = PAIRS_PER_STEP,
):
  """`image` with every edge's entries on the columns it crosses added.

  Args:
    image: (H * W * C,) int32 second-difference image
      (`raster_scanline.difference_image`).
    edges: `Edges` (E,), see `concatenated`.
    raster_size: static (W, H).
    num_channels: static C.
    pairs_per_step: static pairs evaluated per loop step.

  Returns:
    (H * W * C,) int32 image. Cost O(sum over edges of the columns each one
    crosses, rounded up to a whole step), plus O(log E) per pair to find its
    edge.
  """
  first, count = edge_columns(edges, raster_size)
  ends = jnp.cumsum(count)  # pairs of edges 0 .. e
  total = ends[-1]
  last_edge = count.shape[0] - 1

  # One row per edge, so that a pair's edge is one gather (7 separate
  # gathers cost more than the entries). Every value is exact in float32:
  # the weight, channel and column offset are small integers.
  table = jnp.stack(
      [
          edges.left[:, 0],
          edges.left[:, 1],
          edges.right[:, 0],
          edges.right[:, 1],
          edges.inverse_run,
          edges.weight.astype(jnp.float32),
          edges.channel.astype(jnp.float32),
          (first - (ends - count)).astype(jnp.float32),
      ],
      -1,
  )

  def step(state):
    done, image = state
    pair = done + jnp.arange(pairs_per_step, dtype=jnp.int32)
    # The edge that owns a pair: the first whose pairs end past it.
    edge = jnp.minimum(jnp.searchsorted(ends, pair, side="right"), last_edge)
    row = table[edge]
    column = row[:, 7].astype(jnp.int32) + pair
    weight = row[:, 5].astype(jnp.int32)
    mine = raster_scanline.Edges(
        left=row[:, 0:2],
        right=row[:, 2:4],
        inverse_run=row[:, 4],
        weight=jnp.where(pair < total, weight, 0),
        channel=row[:, 6].astype(jnp.int32),
    )
    indices, values = raster_scanline.column_entries(
        mine, column, raster_size, num_channels
    )
    image = image.at[indices.reshape(-1)].add(values.reshape(-1), mode="drop")
    return done + pairs_per_step, image

  _, image = jax.lax.while_loop(
      lambda state: state[0] < total, step, (jnp.int32(0), image)
  )
  return image
