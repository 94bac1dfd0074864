"""Static raster settings, the channel layout and the ego-frame -> pixel mapping.

Geometry follows l5kit: `raster_size` is (W, H) pixels, `pixel_size` metres per
pixel and `ego_center` (cx, cy) the ego's position as fractions of (W, H). An
ego-frame point (x, y) [m] (+x forward, +y left) has continuous pixel coordinates
u = cx * W + x / pixel_size (column axis) and v = (1 - cy) * H - y / pixel_size
(row axis, pointing down), so the ego faces right. As in l5kit (cv2), pixel
(row, col) has its centre at (u, v) = (col, row): it is the square [col - 1/2,
col + 1/2] x [row - 1/2, row + 1/2], and at the defaults the ego centre lies in
the middle of pixel (row 112, col 56).

Raster values are coverage: the fraction of a pixel's area that a channel's
shapes cover, in [0, 1]. float32 and bfloat16 rasters hold it as is; uint8
rasters hold round(255 * coverage) (`encode_coverage`), and readers turn any
raster back into fractions with `coverage_fraction`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

# Map channels after the box channels, in this order (see `channel_names`).
MAP_CHANNELS = (
    "drivable_area",
    "lane_boundaries",
    "crosswalks",
    "lanes_green",
    "lanes_yellow",
    "lanes_red",
)


OUTPUT_DTYPES = ("float32", "bfloat16", "uint8")


class RasterParams(NamedTuple):
  """Static raster settings (hashable, so a static `jax.jit` argument).

  Attributes:
    raster_size: (W, H) pixels.
    pixel_size: metres per pixel.
    ego_center: (cx, cy) fractions of (W, H) where the ego centre lands.
    history_frames: K: box channels for frames 0..K ago (K + 1 each for agents
      and ego); a sample must hold at least K history frames.
    map_layers: draw the six map channels.
    max_box_extent_m, common_box_extent_m, max_large_boxes: unused. Boxes
      were drawn on windows of columns these sized (larger boxes were cut);
      they are now drawn on the columns they cross, whatever their size
      (`raster_pairs`). Kept so that the configs of earlier runs still read.
    max_lane_quad_extent_m: the largest diagonal of a lane-chunk quad (between
      consecutive boundary points, ~2 m long by a lane wide in this project's
      chunks); sets the per-quad window.
    max_lane_segment_m: the longest segment between consecutive boundary
      points (~2 m in this project's chunks); sets the boundary lines' window.
    max_crosswalk_extent_m: the largest crosswalk diagonal drawn in full.
    lane_line_width_px: width of lane boundary lines [px]; with map_coverage
      any width shows (a line of width w covers w px^2 per px of its length);
      without it, at least 1 (a thinner line could miss every pixel centre).
    map_coverage: draw the map channels with exact area coverage, as the
      boxes are (anti-aliased edges), instead of by pixel-centre sampling (a
      pixel is in a shape when its centre is; no map shape vanishes, see
      `raster_centre_runs`). Map-on rasters ~2.4x slower on CPU.
    output_dtype: dtype of the returned raster ("float32", "bfloat16" or
      "uint8"); coverage in [0, 1], stored as round(255 * coverage) in uint8
      (see `encode_coverage`). The model reads any of them as fractions, so a
      narrower raster only saves the memory traffic of writing it (on CPU the
      float32 write is most of a raster's cost), at a resolution of 1/255 for
      uint8 and 8 bits of mantissa for bfloat16.
  """

  raster_size: tuple[int, int] = (224, 224)
  pixel_size: float = 0.5
  ego_center: tuple[float, float] = (0.25, 0.5)
  history_frames: int = 0
  map_layers: bool = True
  max_box_extent_m: float = 20.0
  common_box_extent_m: float = 7.0
  max_large_boxes: int = 8
  max_lane_quad_extent_m: float = 8.0
  max_lane_segment_m: float = 4.0
  max_crosswalk_extent_m: float = 30.0
  lane_line_width_px: float = 1.0
  map_coverage: bool = False
  output_dtype: str = "float32"

  @classmethod
  def from_config(cls, raster_config) -> "RasterParams":
    """Checked `RasterParams` from `config.raster` (errors name the field)."""

    def field(name):
      if name not in raster_config:
        raise ValueError(f"config.raster.{name} is missing")
      return raster_config[name]

    def positive(name):
      value = field(name)
      if not (
          isinstance(value, (int, float)) and math.isfinite(value) and value > 0
      ):
        raise ValueError(
            f"config.raster.{name} must be a positive number, " f"got {value!r}"
        )
      return float(value)

    def pair(name, kind):
      value = field(name)
      if len(value) != 2:
        raise ValueError(
            f"config.raster.{name} must hold 2 values, got " f"{value!r}"
        )
      return tuple(kind(v) for v in value)

    def count(name):
      value = field(name)
      if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(
            f"config.raster.{name} must be an integer >= 0, got " f"{value!r}"
        )
      return value

    size = pair("size", int)
    if min(size) <= 0:
      raise ValueError(
          f"config.raster.size must be positive (W, H), got {size}"
      )

    output_dtype = field("dtype")
    if output_dtype not in OUTPUT_DTYPES:
      raise ValueError(
          f"config.raster.dtype must be one of {OUTPUT_DTYPES}, "
          f"got {output_dtype!r}"
      )

    map_coverage = bool(field("map_coverage"))
    line_width = positive("lane_line_width_px")
    if not map_coverage and line_width < 1.0:
      raise ValueError(
          f"config.raster.lane_line_width_px must be >= 1 with "
          f"config.raster.map_coverage=False (pixel-centre sampling would "
          f"lose thinner lines), got {line_width!r}"
      )

    return cls(
        raster_size=size,
        pixel_size=positive("pixel_size"),
        ego_center=pair("ego_center", float),
        history_frames=count("history_frames"),
        map_layers=bool(field("map_layers")),
        max_box_extent_m=positive("max_box_extent_m"),
        common_box_extent_m=positive("common_box_extent_m"),
        max_large_boxes=count("max_large_boxes"),
        max_lane_quad_extent_m=positive("max_lane_quad_extent_m"),
        max_lane_segment_m=positive("max_lane_segment_m"),
        max_crosswalk_extent_m=positive("max_crosswalk_extent_m"),
        lane_line_width_px=line_width,
        map_coverage=map_coverage,
        output_dtype=output_dtype,
    )


def channel_names(params: RasterParams) -> tuple[str, ...]:
  """Names of the raster channels, in order.

  `agents_k` / `ego_k` are the boxes k frames ago (k = 0..history_frames), then,
  with map layers, `MAP_CHANNELS`: drivable area (every lane, filled), lane
  boundary lines, crosswalks (filled), and the lanes whose traffic light is
  green, yellow or red (filled; NO_LIGHT / UNKNOWN lanes are only drivable).
  """
  frames = range(params.history_frames + 1)
  names = tuple(f"agents_{k}" for k in frames) + tuple(
      f"ego_{k}" for k in frames
  )
  return names + (MAP_CHANNELS if params.map_layers else ())


def num_channels(params: RasterParams) -> int:
  """C = 2 * (history_frames + 1) + (6 if map_layers else 0)."""
  return len(channel_names(params))


def channel_index(params: RasterParams, name: str) -> int:
  """Position of channel `name` (see `channel_names`); ValueError if absent."""
  names = channel_names(params)
  if name not in names:
    raise ValueError(
        f"raster channel {name!r} is not drawn with {params}; "
        f"channels: {names}"
    )
  return names.index(name)


# Stored value of full coverage in integer raster dtypes.
UINT8_FULL_COVERAGE = 255


def encode_coverage(summed, full: int, output_dtype: str):
  """Summed coverage (...) integers (`full` = one pixel) -> stored raster values.

  Coverage is clipped to [0, 1]; float dtypes hold the fraction, uint8 holds
  round(UINT8_FULL_COVERAGE * fraction).
  """
  fraction = jnp.clip(summed, 0, full).astype(jnp.float32) * (1.0 / full)
  if output_dtype == "uint8":
    return jnp.round(fraction * UINT8_FULL_COVERAGE).astype(jnp.uint8)
  return fraction.astype(output_dtype)


def coverage_fraction(raster, dtype=jnp.float32):
  """Raster values of any output dtype (...) -> coverage fractions (...) in `dtype`.

  The inverse of `encode_coverage` (up to its rounding): uint8 is divided by
  UINT8_FULL_COVERAGE, float dtypes are only cast.
  """
  if jnp.issubdtype(raster.dtype, jnp.integer):
    return raster.astype(dtype) * jnp.asarray(1.0 / UINT8_FULL_COVERAGE, dtype)
  return raster.astype(dtype)


def ego_to_pixel(xy, params: RasterParams):
  """Ego-frame points (..., 2) [m] -> raster coords (u, v) (..., 2).

  Pixel (row, col) is centred on (u, v) = (col, row) (see the module docstring).
  """
  width, height = params.raster_size
  cx, cy = params.ego_center
  u = cx * width + xy[..., 0] / params.pixel_size
  v = (1.0 - cy) * height - xy[..., 1] / params.pixel_size
  return jnp.stack([u, v], axis=-1)
