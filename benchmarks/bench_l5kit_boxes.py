r"""Box rasters of the real L5 scene: ours against l5kit 1.5's BoxRasterizer.

  taskset -c 0 python -m benchmarks.bench_l5kit_boxes     # one pinned core

Both draw the same frames of the shared real scene (`single_scene.zarr`) at
224 x 224 px, 0.5 m per pixel, the ego at (0.25, 0.5) of the raster, with 10
history frames, agent and ego boxes only (no map). What each side needs
before drawing is prepared outside the timing: l5kit's per-frame slices of
frames and agent rows (its own label filter runs inside `rasterize`, so it
is timed), our built `Sample`s. Ours is the jitted `rasterize_batch` over all
the frames at once, in float32 and uint8 (`config.raster.dtype`); l5kit is
its `rasterize` called frame by frame (uint8 OpenCV drawing, a float32
result). Per raster figures are the median of `--rounds` alternating rounds
(l5kit, ours float32, ours uint8), each round's ratios taken in that round.
l5kit is optional (how to install it: `_l5kit_rasterizer`); without it only
our side is timed.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time

from absl import flags
import jax
import numpy as np

from avplan_jax.data import l5_zarr
from avplan_jax.data import samples as samples_lib
from avplan_jax.pipeline.raster import rasterize as raster
from benchmarks import flag_args
from benchmarks import goals
from configs import base as base_config

# The shared data sits beside the repository (as CI lays it out), else where
# this workplace keeps it.
_SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared")
if not os.path.isdir(_SHARED):
  _SHARED = "/work/shared"
_SCENE = os.path.join(_SHARED, "data", "l5kit_sample", "single_scene.zarr")
HISTORY = 10
RASTER_SIZE = (224, 224)
PIXEL_SIZE_M = 0.5
EGO_CENTRE = (0.25, 0.5)
LABEL_THRESHOLD = 0.5


def _l5kit_rasterizer():
  """l5kit's BoxRasterizer for the settings above, or None if not installed.

  l5kit 1.5 pins numpy 1.19 and torch < 2, which do not install on this
  Python; its rasterization needs only numpy and OpenCV, so install it apart:

    pip install --no-deps l5kit==1.5.0
    pip install opencv-python-headless prettytable transforms3d pymap3d
  """
  # l5kit's generated protobuf modules predate protobuf 4's C parser.
  os.environ.setdefault("PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION", "python")
  try:
    from l5kit.rasterization import box_rasterizer  # pylint: disable=g-import-not-at-top
    from l5kit.rasterization import render_context  # pylint: disable=g-import-not-at-top
  except ImportError:
    return None
  # l5kit 1.5 casts with `np.int`, an alias numpy 1.24 removed; it meant int.
  if not hasattr(np, "int"):
    np.int = int
  context = render_context.RenderContext(
      raster_size_px=np.asarray(RASTER_SIZE),
      pixel_size_m=np.asarray([PIXEL_SIZE_M, PIXEL_SIZE_M]),
      center_in_raster_ratio=np.asarray(EGO_CENTRE),
      set_origin_to_bottom=True,
  )
  return box_rasterizer.BoxRasterizer(
      context,
      filter_agents_threshold=LABEL_THRESHOLD,
      history_num_frames=HISTORY,
  )


def _l5kit_inputs(path, frame_indices):
  """Per frame: (history frames newest first, their agent rows, no faces)."""
  arrays = l5_zarr.open_l5_group(path)
  frames = l5_zarr.read_rows(
      arrays["frames"], 0, arrays["frames"].shape[0], path
  )
  agents = l5_zarr.read_rows(
      arrays["agents"], 0, arrays["agents"].shape[0], path
  )
  inputs = []
  for index in frame_indices:
    history = frames[index - HISTORY : index + 1][::-1]
    rows = [agents[slice(*frame["agent_index_interval"])] for frame in history]
    inputs.append((history, rows, [np.zeros((0,))] * len(history)))
  return inputs


def _our_samples(path, frame_indices, max_agents):
  """`Sample`s (K, ...) of the frames with `max_agents` agent slots."""
  options = dataclasses.replace(
      l5_zarr.SceneReadOptions.from_config(base_config.get_config().data),
      history_frames=HISTORY,
  )
  scene, _ = l5_zarr.L5ZarrDataset(path, options).read_scene(0)
  shape = samples_lib.SampleShape(
      history_frames=HISTORY,
      future_frames=options.future_frames,
      max_agents=max_agents,
      max_lanes=1,
      max_crosswalks=1,
  )
  batch = samples_lib.samples_at_frames(
      scene, np.asarray(frame_indices, np.int32), shape
  )
  return jax.device_put(batch)


def _seconds(fn) -> float:
  start = time.perf_counter()
  jax.block_until_ready(fn())
  return time.perf_counter() - start


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_string("scene", _SCENE, "an L5 zarr dataset")
  flags.DEFINE_integer("frames", 64, "frames drawn")
  flags.DEFINE_integer("rounds", 5, "alternating timed rounds (median)")
  flags.DEFINE_integer(
      "max-agents",
      base_config.get_config().data.max_agents,
      "agent slots per sample (default: the base config's); the scene "
      "keeps at most 32 agents per frame after l5kit's label filter, so 48 "
      "or more draw every one",
  )


def main(args):
  frame_indices = list(range(HISTORY, HISTORY + args.frames))
  batch = _our_samples(args.scene, frame_indices, args.max_agents)
  ours = {}
  for dtype in ("float32", "uint8"):
    params = raster.RasterParams(
        raster_size=RASTER_SIZE,
        pixel_size=PIXEL_SIZE_M,
        ego_center=EGO_CENTRE,
        history_frames=HISTORY,
        map_layers=False,
        output_dtype=dtype,
    )
    fn = jax.jit(raster.rasterize_batch, static_argnames="params")
    jax.block_until_ready(fn(batch, params=params))  # compile
    ours[dtype] = lambda f=fn, p=params: f(batch, params=p)
  l5kit = _l5kit_rasterizer()
  inputs = _l5kit_inputs(args.scene, frame_indices) if l5kit else []

  def l5kit_all():
    return [l5kit.rasterize(*one) for one in inputs]

  per_raster = {"l5kit": [], "float32": [], "uint8": []}
  for _ in range(args.rounds):
    if l5kit:
      per_raster["l5kit"].append(_seconds(l5kit_all) / args.frames)
    for dtype, fn in ours.items():
      per_raster[dtype].append(_seconds(fn) / args.frames)
  print(
      f"jax {jax.__version__} on {jax.devices()[0].device_kind}: {args.frames} "
      f"frames of {os.path.basename(os.path.normpath(args.scene))}, "
      f"{RASTER_SIZE[0]} px, {PIXEL_SIZE_M} m, {HISTORY} history frames, boxes "
      f"only; median of {args.rounds} alternating rounds"
  )
  speedups = {}
  for name, times in per_raster.items():
    if not times:
      print(f"  {name:>8}: not installed (see this script's docstring)")
      continue
    line = f"  {name:>8}: {statistics.median(times) * 1e3:6.2f} ms per raster"
    if name != "l5kit" and per_raster["l5kit"]:
      ratios = [a / b for a, b in zip(per_raster["l5kit"], times)]
      speedups[name] = statistics.median(ratios)
      line += f"   {speedups[name]:.2f}x l5kit's speed"
    print(line)
  for name, speedup in speedups.items():
    print(goals.goal_line(goals.L5_BOXES_SPEEDUP, speedup, f"{name} output"))


if __name__ == "__main__":
  flag_args.run(define_flags, main)
