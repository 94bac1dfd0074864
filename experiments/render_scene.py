r"""Draws a scene of an L5-layout dataset: a PNG, an animated GIF or PNG frames.

  python -m experiments.render_scene --data /tmp/avplan_data/synthetic_train \
      --scene 0 --out /tmp/scene0.gif [--every 5] [--radius 50]

What is written is decided by the suffix of `--out`: .png draws one frame
(`--frame`), .gif animates every `--every`-th frame (played at twice real time),
a path without a suffix is a folder that receives one PNG per drawn frame; any
other suffix is refused. Lanes grey, stop lines in their light's colour,
crosswalks white, buildings beige (synthetic data: rebuilt from the city seed
in `synthetic.json`), agents coloured by class (hollow if the label filter
drops them), the ego red with its next 3 s of path.
"""

from absl import app
from absl import flags

from avplan_jax import cli
from avplan_jax.plots import animation
from avplan_jax.plots import scene_animation

_DATA = flags.DEFINE_string("data", None, "Dataset folder (L5 layout).")
_SCENE = flags.DEFINE_integer(
    "scene", 0, "Scene index in the dataset.", lower_bound=0
)
_OUT = flags.DEFINE_string(
    "out",
    None,
    "Output, by suffix: FILE.png (one frame), FILE.gif (an "
    "animation) or a path without suffix (a folder of PNG frames).",
)
_FRAME = flags.DEFINE_integer(
    "frame", 0, "Frame drawn into a .png.", lower_bound=0
)
_EVERY = flags.DEFINE_integer(
    "every", 5, "Frame stride of a .gif or folder.", lower_bound=1
)
_RADIUS = flags.DEFINE_float(
    "radius", 50.0, "Half width of the view [m].", lower_bound=1.0
)
_SIZE = flags.DEFINE_integer("size", 360, "Image size [px].", lower_bound=16)
flags.mark_flags_as_required(["data", "out"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  animation.output_kind(_OUT.value)  # a bad suffix fails before any reading
  view = scene_animation.load_scene(_DATA.value, _SCENE.value)
  written = animation.save(
      view,
      _OUT.value,
      frame=_FRAME.value,
      every=_EVERY.value,
      radius_m=_RADIUS.value,
      size_px=_SIZE.value,
  )
  print(f"wrote {len(written)} file(s): {written[0]}")


if __name__ == "__main__":
  cli.run(main)
