r"""Draws what the planner sees at one frame of one scene.

  python -m experiments.render --data /path/to/scenes.zarr --scene 0 \
      --frame 50 --out /tmp/frame.png [--config configs/base.py] \
      [--config.raster.history_frames=10] \
      [--config.degrade.range_m=20 --config.degrade.fov_deg=70] [--perturbed]

Writes FILE.png (an RGB composite of the raster channels) and FILE.npy beside it
(the raw (H, W, C) float32 channels, in `rasterize.channel_names` order): the
AV-grade input evaluation sees, whatever `config.degrade` says.

When `config.degrade` degrades (any knob off AV-grade, or a sensor fleet), the
input as training sees it is drawn too, to FILE_degraded.png/.npy, with the
run's degradation seed. --perturbed adds FILE_perturbed.png/.npy: the training
perturbation of the ego (after the degradation), always applied, drawn by
--perturb_seed. With more than one picture, FILE_compare.png shows them side by
side: AV-grade | degraded | perturbed.
"""

from __future__ import annotations

from absl import app
from absl import flags
from ml_collections import config_flags

from avplan_jax import cli

from avplan_jax.plots import raster_image
from configs import base

_CONFIG = config_flags.DEFINE_config_file(
    "config",
    base.__file__,
    "Experiment config (its data, raster, degrade and perturb parts).",
)
_DATA = flags.DEFINE_string(
    "data", None, "L5-layout dataset (.zarr or folder)."
)
_SCENE = flags.DEFINE_integer("scene", 0, "Scene index in the dataset.")
_FRAME = flags.DEFINE_integer("frame", 0, "Frame index within the scene.")
_OUT = flags.DEFINE_string("out", None, "PNG to write (FILE.npy goes beside).")
_PERTURBED = flags.DEFINE_bool(
    "perturbed", False, "Also draw the perturbed input (FILE_perturbed.png)."
)
_PERTURB_SEED = flags.DEFINE_integer(
    "perturb_seed", 0, "Seed of the perturbation drawn with --perturbed."
)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  # Imported here: the readers (zarr, protobuf) are only needed by the command.
  from avplan_jax.data import datasets  # pylint: disable=g-import-not-at-top
  from avplan_jax.pipeline.raster import rasterize  # pylint: disable=g-import-not-at-top

  config = _CONFIG.value
  source = datasets.open_scene_source(_DATA.value, config)
  batch = raster_image.scene_frame_sample(
      source, _SCENE.value, _FRAME.value, config
  )
  views = raster_image.training_views(
      batch, config, _PERTURBED.value, _PERTURB_SEED.value
  )
  written = raster_image.render_views(
      views, rasterize.RasterParams.from_config(config.raster), _OUT.value
  )
  # Printed, not logged: entry points log at WARNING by default.
  compare = raster_image.view_path(_OUT.value, raster_image.COMPARE_SUFFIX)
  for path in written:
    beside = (
        "" if path == compare else f" and {raster_image.channels_path(path)}"
    )
    print(f"wrote {path}{beside}")


if __name__ == "__main__":
  flags.mark_flags_as_required(["data", "out"])
  cli.run(main)
