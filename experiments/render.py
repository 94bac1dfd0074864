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
from ml_collections import config_flags

from avplan_jax import cli

from avplan_jax.workflows import raster_image
from configs import base

_CONFIG = config_flags.DEFINE_config_file(
    "config", base.__file__, "Experiment config (its data and raster parts)."
)
_DATA = flags.DEFINE_string(
    "data", None, "L5-layout dataset (.zarr or folder)."
)
_SCENE = flags.DEFINE_integer("scene", 0, "Scene index in the dataset.")
_FRAME = flags.DEFINE_integer("frame", 0, "Frame index within the scene.")
_OUT = flags.DEFINE_string("out", None, "PNG to write (FILE.npy goes beside).")


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  # Imported here: the readers (zarr, protobuf) are only needed by the command.
  from avplan_jax.data import datasets  # pylint: disable=g-import-not-at-top

  config = _CONFIG.value
  source = datasets.open_scene_source(_DATA.value, config)
  raster_image.render_scene_frame(
      source, _SCENE.value, _FRAME.value, config, _OUT.value
  )
  # Printed, not logged: entry points log at WARNING by default.
  print(f"wrote {_OUT.value} and {raster_image.channels_path(_OUT.value)}")


if __name__ == "__main__":
  flags.mark_flags_as_required(["data", "out"])
  cli.run(main)
