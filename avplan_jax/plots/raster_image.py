"""RGB pictures of BEV rasters: what the planner sees, for people.

The raster's channels are painted in layers, back to front: drivable area, the
lanes' light colours, crosswalks, lane boundaries, then agent and ego boxes from
the oldest history frame to the current one, older frames fainter.

`scene_frame_views` gives the input of a frame as evaluation sees it (AV-grade)
and, as training sees it, degraded by `config.degrade` and perturbed by
`config.perturb`; `render_views` draws them, side by side when several.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image
from PIL import ImageDraw

from avplan_jax.data import samples
from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import degrade as degrade_lib
from avplan_jax.pipeline.sensors import fleet_mix
from avplan_jax.pipeline.perturb import perturb as perturb_lib
from avplan_jax.pipeline.raster import rasterize as raster
from avplan_jax.train import inputs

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
# Views of a frame, in the order they are drawn side by side; the AV-grade
# one is written to the path asked for, the others beside it (FILE_<view>.png).
VIEWS = ("av_grade", "degraded", "perturbed")
COMPARE_SUFFIX = "compare"
PANEL_GAP_PX = 4
LABEL_COLOUR = (255, 255, 255)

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


def scene_frame_sample(
    source, scene_index: int, frame: int, config
) -> structs.Sample:
  """The AV-grade sample (batch of 1) of frame `frame` of a scene of `source`.

  Args:
    source: a scene source (`avplan_jax.data.datasets.SceneSource`): has
      `num_scenes` and `read_scene(i) -> SceneLog`.
    scene_index: scene to read.
    frame: current frame; the sample is seen from the logged ego pose.
    config: experiment config (`config.data` sizes).

  Returns:
    `Sample` with leading batch dimension 1.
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
  return samples.samples_at_frames(scene, jnp.array([frame]), shape)


def degrades(config) -> bool:
  """Whether `config.degrade` changes the input (knobs or a sensor fleet)."""
  knobs = degrade_lib.DegradeParams.from_config(config.degrade)
  fleet = fleet_mix.Fleet.from_config(config.degrade.fleet)
  return knobs != degrade_lib.DegradeParams() or fleet is not None


def training_views(
    batch: structs.Sample, config, perturbed: bool = False, perturb_seed=0
) -> dict[str, structs.Sample]:
  """The input of a (batch of) sample(s) as evaluation and training see it.

  Args:
    batch: AV-grade `Sample` (B, ...).
    config: the run config (`degrade`, `perturb`, `seed`).
    perturbed: add the training perturbation of the ego, drawn after the
      degradation as training does, always applied (probability 1: a picture
      of an unperturbed sample would show nothing).
    perturb_seed: keys the perturbation draw.

  Returns:
    {"av_grade": batch, "degraded": ... if `degrades(config)`, "perturbed": ...
    if asked}, in `VIEWS` order. The degradation noise is keyed as in training
    (`inputs.degrade_seed`), so a track gets the draws training gave it.
  """
  views = {"av_grade": batch}
  sensed = batch
  if degrades(config):
    sensed = inputs.sense_batch(
        batch,
        degrade_lib.DegradeParams.from_config(config.degrade),
        fleet_mix.Fleet.from_config(config.degrade.fleet),
        inputs.degrade_seed(config),
    )
    views["degraded"] = sensed
  if perturbed:
    params = perturb_lib.PerturbParams.from_config(config.perturb)
    solver = perturb_lib.checked_solver(
        config.perturb.get("solver", perturb_lib.SOLVER_BEFORE_THE_FIELD)
    )
    keys = jax.random.split(
        jax.random.key(perturb_seed), sensed.ego_pose.shape[0]
    )
    views["perturbed"] = perturb_lib.perturb_batch(
        sensed, params._replace(probability=1.0), keys, solver
    )
  return views


def view_path(out_path: str, view: str) -> str:
  """Where view `view` of `render_views` goes: FILE.png, or FILE_<view>.png."""
  if view == "av_grade":
    return out_path
  stem, suffix = os.path.splitext(out_path)
  return f"{stem}_{view}{suffix}"


def side_by_side(pictures: dict[str, np.ndarray]) -> Image.Image:
  """One image of (H, W, 3) uint8 pictures left to right, each labelled."""
  height = max(p.shape[0] for p in pictures.values())
  width = sum(p.shape[1] for p in pictures.values())
  width += PANEL_GAP_PX * (len(pictures) - 1)
  canvas = Image.new("RGB", (width, height), (0, 0, 0))
  draw = ImageDraw.Draw(canvas)
  left = 0
  for name, picture in pictures.items():
    canvas.paste(Image.fromarray(picture), (left, 0))
    draw.text((left + 3, 2), name.replace("_", "-"), fill=LABEL_COLOUR)
    left += picture.shape[1] + PANEL_GAP_PX
  return canvas


def render_views(
    views: dict[str, structs.Sample],
    params: raster.RasterParams,
    out_path: str,
) -> list[str]:
  """Writes each view's picture and channels, and with several views the
  comparison FILE_compare.png (AV-grade | degraded | perturbed).

  Args:
    views: `training_views` of a batch of 1.
    params: raster settings.
    out_path: the AV-grade PNG; the others go beside it (`view_path`).

  Returns:
    The PNG files written (each has its FILE.npy channels beside it).
  """
  written, pictures = [], {}
  for name, batch in views.items():
    sample = jax.tree_util.tree_map(lambda x: x[0], batch)
    path = view_path(out_path, name)
    render_sample_to_png(sample, params, path)
    pictures[name] = np.asarray(Image.open(path))
    written.append(path)
  if len(views) > 1:
    path = view_path(out_path, COMPARE_SUFFIX)
    side_by_side(pictures).save(path)
    written.append(path)
  return written


def render_scene_frame(
    source, scene_index: int, frame: int, config, out_path: str
):
  """Renders the AV-grade input at frame `frame` of scene `scene_index`.

  Args:
    source: a scene source (see `scene_frame_sample`).
    scene_index: scene to read.
    frame: current frame; the sample is seen from the logged ego pose.
    config: experiment config (`config.data` sizes, `config.raster`).
    out_path: PNG path; the raw channels go to FILE.npy.

  Returns:
    (H, W, C) float32 raster written.
  """
  batch = scene_frame_sample(source, scene_index, frame, config)
  sample = jax.tree_util.tree_map(lambda x: x[0], batch)
  params = raster.RasterParams.from_config(config.raster)
  return render_sample_to_png(sample, params, out_path)
