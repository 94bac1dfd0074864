r"""Draws a scene of an L5-layout dataset: a PNG, an animated GIF or PNG frames.

  python -m experiments.render_scene --data /tmp/avplan_data/synthetic_train \
      --scene 0 --out /tmp/scene0.gif [--every 5] [--radius 50]

`--out` ending in .png draws one frame (`--frame`), .gif animates every
`--every`-th frame (played at twice real time), anything else is a folder that
receives one PNG per drawn frame. Lanes grey, stop lines in their light's colour,
crosswalks white, agents coloured by class (hollow if the label filter drops
them), the ego red with its next 3 s of path.
"""

import argparse

from avplan_jax.synthetic import animation


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--data", required=True, help="dataset folder")
  parser.add_argument("--scene", type=int, default=0)
  parser.add_argument("--out", required=True, help=".png, .gif or a folder")
  parser.add_argument("--frame", type=int, default=0, help="frame of a .png")
  parser.add_argument("--every", type=int, default=5, help="frame stride")
  parser.add_argument("--radius", type=float, default=50.0,
                      help="half width of the view [m]")
  parser.add_argument("--size", type=int, default=360, help="image size [px]")
  args = parser.parse_args(argv)
  view = animation.load_scene(args.data, args.scene)
  written = animation.save(view, args.out, frame=args.frame, every=args.every,
                           radius_m=args.radius, size_px=args.size)
  print(f"wrote {len(written)} file(s): {written[0]}")


if __name__ == "__main__":
  main()
