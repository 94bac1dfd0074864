"""RGB pictures of BEV rasters: what the planner sees, for people.

The raster's channels are painted in layers, back to front: drivable area, the
lanes' light colours, crosswalks, lane boundaries, then agent and ego boxes from
the oldest history frame to the current one, older frames fainter.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from avplan_jax.data import samples
from avplan_jax.data import structs
from avplan_jax.pipeline import rasterize as raster

BACKGROUND = (0.08, 0.08, 0.10)
# (channel, RGB colour, opacity) of the map layers, painted in this order.
MAP_LAYERS = (
    ("drivable_area", (0.36, 0.36, 0.40), 1.0),
    ("lanes_green", (0.10, 0.55, 0.20), 0.8),
    ("lanes_yellow", (0.80, 0.65, 0.10), 0.8),
    ("lanes_red", (0.75, 0.15, 0.15), 0.8),
    ("crosswalks", (0.80, 0.80, 0.80), 0.6),
    ("lane_boundaries", (0.90, 0.90, 0.90), 1.0),
)
AGENT_COLOUR = (0.25, 0.50, 1.00)
EGO_COLOUR = (0.10, 1.00, 0.35)
# Opacity of the oldest history frame; the current frame is opaque.
OLDEST_FRAME_OPACITY = 0.25

_rasterize = jax.jit(raster.rasterize, static_argnames="params")


def history_opacity(frames_ago: int, history_frames: int) -> float:
  """Opacity of the boxes `frames_ago` frames back: 1 now, fading linearly."""
  if history_frames == 0:
    return 1.0
  return 1.0 - (1.0 - OLDEST_FRAME_OPACITY) * frames_ago / history_frames


def raster_to_rgb(image, params: raster.RasterParams) -> np.ndarray:
  """Composite of raster channels as an RGB picture.

  Args:
    image: (..., H, W, C) raster (numpy or jax) of any raster dtype (uint8
      holds 255 * coverage), channels as in `raster.channel_names(params)`;
      each channel's coverage scales the opacity of its colour.
    params: the settings it was drawn with.

  Returns:
    (..., H, W, 3) float32 RGB in [0, 1], row 0 at the top.
  """
  image = np.asarray(raster.coverage_fraction(jnp.asarray(image)))
  names = raster.channel_names(params)
  if image.shape[-1] != len(names):
    raise ValueError(
        f"raster has {image.shape[-1]} channels, but {params} "
        f"draws {len(names)}: {names}"
    )
  rgb = np.broadcast_to(np.float32(BACKGROUND), image.shape[:-1] + (3,)).copy()

  def paint(name, colour, opacity):
    weight = opacity * image[..., names.index(name), None]
    rgb[...] = rgb * (1.0 - weight) + np.float32(colour) * weight

  if params.map_layers:
    for name, colour, opacity in MAP_LAYERS:
      paint(name, colour, opacity)
  for frames_ago in reversed(range(params.history_frames + 1)):
    opacity = history_opacity(frames_ago, params.history_frames)
    paint(f"agents_{frames_ago}", AGENT_COLOUR, opacity)
    paint(f"ego_{frames_ago}", EGO_COLOUR, opacity)
  return rgb


def channels_path(png_path: str) -> str:
  """Where `render_sample_to_png` puts the raw channels: FILE.png -> FILE.npy."""
  return os.path.splitext(png_path)[0] + ".npy"


def render_sample_to_png(
    sample: structs.Sample, params: raster.RasterParams, path: str
) -> np.ndarray:
  """Rasterizes an unbatched sample, writes its picture and raw channels.

  Args:
    sample: unbatched `Sample`.
    params: raster settings.
    path: the PNG to write; the (H, W, C) float32 channels go to
      `channels_path(path)` beside it.

  Returns:
    (H, W, C) float32 raster that was written.
  """
  if np.ndim(sample.ego_pose) != 1:
    raise ValueError(
        f"{path}: render_sample_to_png takes one unbatched sample, "
        f"got ego_pose of shape {np.shape(sample.ego_pose)}"
    )
  image = np.asarray(_rasterize(sample, params=params))
  rgb = raster_to_rgb(image, params)
  folder = os.path.dirname(os.path.abspath(path))
  os.makedirs(folder, exist_ok=True)
  Image.fromarray(np.round(rgb * 255.0).astype(np.uint8)).save(path)
  np.save(channels_path(path), image)
  return image


def render_scene_frame(
    source, scene_index: int, frame: int, config, out_path: str
):
  """Renders frame `frame` of scene `scene_index` of `source` to `out_path`.

  Args:
    source: a scene source (`avplan_jax.data.datasets.SceneSource`): has
      `num_scenes` and `read_scene(i) -> SceneLog`.
    scene_index: scene to read.
    frame: current frame; the sample is seen from the logged ego pose.
    config: experiment config (`config.data` sizes, `config.raster`).
    out_path: PNG path; the raw channels go to FILE.npy.

  Returns:
    (H, W, C) float32 raster written.
  """
  if not 0 <= scene_index < source.num_scenes:
    raise ValueError(
        f"{source.path}: --scene={scene_index} is out of range "
        f"(the dataset has {source.num_scenes} scenes)"
    )
  scene = source.read_scene(scene_index)
  num_frames = int(scene.num_frames)
  if not 0 <= frame < num_frames:
    raise ValueError(
        f"{source.path}: --frame={frame} is out of range (scene "
        f"{scene_index} has {num_frames} frames)"
    )
  shape = samples.SampleShape.from_config(config.data)
  batch = samples.samples_at_frames(scene, jnp.array([frame]), shape)
  sample = jax.tree_util.tree_map(lambda x: x[0], batch)
  params = raster.RasterParams.from_config(config.raster)
  return render_sample_to_png(sample, params, out_path)
