"""Fitted window scans (`raster_windows`): fewer columns, the same coverage."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.pipeline.raster import raster_centre_runs
from avplan_jax.pipeline.raster import raster_scanline
from avplan_jax.pipeline.raster import raster_windows

SIZE = (40, 30)  # (W, H)
CHANNELS = 2
WINDOW = 16


def test_columns_needed_counts_from_the_widest_drawn_shape():
  def needed(offsets, can_draw, columns=9):
    return int(
        raster_windows.columns_needed(
            jnp.asarray(offsets, jnp.float32), jnp.asarray(can_draw), columns
        )
    )

  # floor(3.7) + 2: the wide shape that does not draw is left out.
  assert needed([0.2, 3.7, 10.0], [True, True, False]) == 5
  assert needed([0.2, 3.7, 10.0], [True, True, True]) == 9  # clipped to K
  assert needed([3.0], [True]) == 5  # an exact integer keeps its margin
  assert needed([-4.0, 2.0], [True, False]) == 0  # left of its window
  assert needed([1.0, 1.0], [False, False]) == 0  # nothing draws
  assert needed([np.nan, 0.0], [True, True]) == 9  # unknown: every column
  assert needed([np.inf], [True]) == 9


def _rectangles(rng, count, max_half_length):
  """Rectangles of every size up to the window, some off the image or dropped."""
  yaw = rng.uniform(-np.pi, np.pi, count)
  centre = rng.uniform([-8, -6], [SIZE[0] + 8, SIZE[1] + 6], (count, 2))
  half_extent = np.stack(
      [
          rng.uniform(0.2, max_half_length, count),
          rng.uniform(0.2, 1.5, count),
      ],
      -1,
  )
  channel = rng.choice([-1, 0, 1, CHANNELS], count, p=[0.2, 0.35, 0.35, 0.1])
  return raster_scanline.Rectangles(
      centre=jnp.asarray(centre, jnp.float32),
      direction=jnp.asarray(
          np.stack([np.cos(yaw), np.sin(yaw)], -1), jnp.float32
      ),
      half_extent=jnp.asarray(half_extent, jnp.float32),
      channel=jnp.asarray(channel, jnp.int32),
  )


def _as_quads(rectangles):
  return raster_scanline.Polygons(
      vertices=raster_scanline.rectangle_corners(rectangles),
      vertex_valid=jnp.ones(rectangles.channel.shape + (4,), bool),
      channel=rectangles.channel,
  )


KINDS = {
    "rectangle differences": (
        raster_scanline.rectangle_differences,
        lambda r: r,
        lambda entries: raster_scanline.coverage([entries], SIZE, CHANNELS),
    ),
    "polygon differences": (
        raster_scanline.polygon_differences,
        _as_quads,
        lambda entries: raster_scanline.coverage([entries], SIZE, CHANNELS),
    ),
    "rectangle runs": (
        raster_centre_runs.rectangle_runs,
        lambda r: r,
        lambda entries: raster_scanline.coverage([], SIZE, CHANNELS, [entries]),
    ),
    "polygon runs": (
        raster_centre_runs.polygon_runs,
        _as_quads,
        lambda entries: raster_scanline.coverage([], SIZE, CHANNELS, [entries]),
    ),
}


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("max_half_length", [1.5, 3.0, 10.0])
def test_fitted_windows_keep_the_coverage_to_the_bit(kind, max_half_length):
  # Shapes up to 3 px, 6 px and (cut by the window) 20 px long: the fitted
  # scan skips columns in the first two cases and none in the last.
  entries_of, shapes_of, draw = KINDS[kind]
  rng = np.random.default_rng(int(10 * max_half_length))
  shapes = shapes_of(_rectangles(rng, 24, max_half_length))

  def coverage(fitted):
    # Both jitted: op-by-op dispatch rounds some entries differently.
    return np.asarray(
        jax.jit(lambda s: draw(entries_of(s, WINDOW, SIZE, CHANNELS, fitted)))(
            shapes
        )
    )

  every_column, fitted = coverage(False), coverage(True)
  np.testing.assert_array_equal(fitted, every_column)
  assert every_column.sum() > 0


def test_fitted_scan_skips_the_columns_right_of_every_shape():
  # Direct evidence that the skip path runs: the skipped columns' entries are
  # the dropped value, which evaluating them would not give everywhere.
  rng = np.random.default_rng(3)
  shapes = _rectangles(rng, 24, 1.5)
  end = SIZE[0] * SIZE[1] * CHANNELS
  starts, _ = jax.jit(
      lambda s: raster_centre_runs.rectangle_runs(
          s, WINDOW, SIZE, CHANNELS, fitted=True
      )
  )(shapes)
  by_column = np.asarray(starts).reshape(WINDOW, -1)
  drawn_columns = np.flatnonzero((by_column < end).any(axis=1))
  assert 0 < drawn_columns.max() + 1 < WINDOW // 2
  assert (by_column[WINDOW // 2 :] == end).all()


def test_scan_window_under_vmap_evaluates_where_needed():
  # Under vmap the per-column cond becomes a select: still the same entries.
  def entries(k):
    return (jnp.full((3,), 10 + k, jnp.int32),)

  needed = jnp.array([0, 2, 5], jnp.int32)
  (stacked,) = jax.jit(
      jax.vmap(lambda n: raster_windows.scan_window(entries, 4, n, (-1,)))
  )(needed)
  expected = np.where(
      np.arange(4)[None, :, None] < np.asarray(needed)[:, None, None],
      10 + np.arange(4)[None, :, None],
      -1,
  )
  np.testing.assert_array_equal(
      np.asarray(stacked), np.broadcast_to(expected, (3, 4, 3))
  )
