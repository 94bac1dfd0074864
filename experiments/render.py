r"""Draws what the planner sees at one frame of one scene.

  python -m experiments.render --data /path/to/scenes.zarr --scene 0 \
      --frame 50 --out /tmp/frame.png [--config configs/base.py] \
      [--config.raster.history_frames=10]

Writes FILE.png (an RGB composite of the raster channels) and FILE.npy beside it
(the raw (H, W, C) float32 channels, in `rasterize.channel_names` order).
"""

from __future__ import annotations

from absl import app
from absl import flags
import jax
import jax.numpy as jnp
from ml_collections import config_flags

from avplan_jax.data import samples
from avplan_jax.pipeline import rasterize
from avplan_jax.plots import raster_image

_CONFIG = config_flags.DEFINE_config_file(
    "config", "configs/base.py", "Experiment config (its data and raster parts).")
_DATA = flags.DEFINE_string("data", None, "L5-layout dataset (.zarr or folder).")
_SCENE = flags.DEFINE_integer("scene", 0, "Scene index in the dataset.")
_FRAME = flags.DEFINE_integer("frame", 0, "Frame index within the scene.")
_OUT = flags.DEFINE_string("out", None, "PNG to write (FILE.npy goes beside).")


def render_scene_frame(source, scene_index: int, frame: int, config,
                       out_path: str):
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
    raise ValueError(f"{source.path}: --scene={scene_index} is out of range "
                     f"(the dataset has {source.num_scenes} scenes)")
  scene = source.read_scene(scene_index)
  num_frames = int(scene.num_frames)
  if not 0 <= frame < num_frames:
    raise ValueError(f"{source.path}: --frame={frame} is out of range (scene "
                     f"{scene_index} has {num_frames} frames)")
  shape = samples.SampleShape.from_config(config.data)
  batch = samples.samples_at_frames(scene, jnp.array([frame]), shape)
  sample = jax.tree_util.tree_map(lambda x: x[0], batch)
  params = rasterize.RasterParams.from_config(config.raster)
  return raster_image.render_sample_to_png(sample, params, out_path)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  # Imported here so that the rendering above is usable without the readers.
  from avplan_jax.data import datasets  # pylint: disable=g-import-not-at-top
  config = _CONFIG.value
  source = datasets.open_scene_source(_DATA.value, config)
  render_scene_frame(source, _SCENE.value, _FRAME.value, config, _OUT.value)
  # Printed, not logged: entry points log at WARNING by default.
  print(f"wrote {_OUT.value} and {raster_image.channels_path(_OUT.value)}")


if __name__ == "__main__":
  flags.mark_flags_as_required(["data", "out"])
  # Library INFO logs (orbax, tfds) drown the progress bars; --verbosity=0 shows them.
  flags.FLAGS.set_default("verbosity", -1)
  app.run(main)
