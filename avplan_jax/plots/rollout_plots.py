"""Pictures of a planner's drives: closed-loop GIFs and open-loop grids.

Drawn from plain arrays (a host `SceneLog`, poses, predictions), so they show
what the evaluation computed: the simulated ego (red) against the expert's
logged path (grey, dashed; the expert's box hollow), the logged agents (blue),
and the moment the rollout stopped (a collision or leaving the reference)
marked on the last frame, which is held longer.
"""

from __future__ import annotations

import math
import os

from matplotlib import collections as mcollections
from matplotlib import figure as mfigure
from matplotlib.backends import backend_agg
import numpy as np
from PIL import Image

from avplan_jax import host_geometry
from avplan_jax.data import structs
from avplan_jax.plots import animation

EGO_COLOUR = animation.EGO_COLOUR
EXPERT_COLOUR = "#4a5568"
AGENT_COLOUR = "#2b6cb0"
LANE_COLOUR = "#cbd5e0"
STOP_COLOURS = {"collision": "#e53e3e", "off_reference": "#dd6b20"}
MAX_GIF_FRAMES = 60  # a longer drive is drawn every k-th step
FRAME_MS = 100  # real time at 10 Hz for every step drawn
LAST_FRAME_MS = 1500


def _lanes(ax, scene_map: structs.MapPolylines, lw=0.5) -> None:
  """Both boundaries of every lane chunk, light grey."""
  lines = []
  for side in (scene_map.lane_left, scene_map.lane_right):
    for points, valid in zip(
        np.asarray(side), np.asarray(scene_map.lane_valid)
    ):
      if valid.sum() > 1:
        lines.append(points[valid])
  ax.add_collection(
      mcollections.LineCollection(lines, colors=LANE_COLOUR, linewidths=lw)
  )


def _boxes(xy, yaw, length, width):
  """(N, 4, 2) corners of boxes (N,) given by centre, heading and size."""
  return host_geometry.box_corners_np(
      np.asarray(xy, np.float64),
      np.asarray(yaw, np.float64),
      np.asarray(length, np.float64),
      np.asarray(width, np.float64),
  )


def _ego_box(pose):
  return _boxes(
      pose[None, :2],
      pose[None, 2],
      np.float64(structs.EGO_LENGTH_M),
      np.float64(structs.EGO_WIDTH_M),
  )


def drawn_steps(num_steps: int, max_frames: int = MAX_GIF_FRAMES) -> list[int]:
  """Steps 0..num_steps (0 = the start) drawn in a GIF: every k-th, at most
  about `max_frames`, always the last."""
  every = max(1, math.ceil((num_steps + 1) / max_frames))
  steps = list(range(0, num_steps + 1, every))
  return steps if steps[-1] == num_steps else steps + [num_steps]


def closed_loop_frames(
    scene: structs.SceneLog,
    driven: np.ndarray,
    start_frame: int,
    stop_reason: str,
    title: str,
    radius_m: float = 40.0,
    size_px: int = 320,
) -> list[Image.Image]:
  """RGB frames of one closed-loop drive, centred on the simulated ego.

  Args:
    scene: unbatched host `SceneLog` (scene frame).
    driven: (n, 3) simulated ego poses after each step (`closed_loop.
      driven_paths`); step k puts the ego at frame start_frame + k + 1.
    start_frame: frame of the logged pose the drive starts from.
    stop_reason: the rollout's stop reason ("end", "collision", ...); a
      collision or off-reference stop is marked on the last frame.
    title: text at the top left of every frame.
    radius_m: half the side of the square shown [m].
    size_px: picture side [px].
  """
  num_frames = int(scene.num_frames)
  expert = np.concatenate(
      [np.asarray(scene.ego_xy), np.asarray(scene.ego_yaw)[:, None]], axis=1
  )[:num_frames]
  poses = np.concatenate([expert[start_frame][None], driven], axis=0)
  fig, ax = animation.square_figure(size_px)
  _lanes(ax, scene.map)
  ax.plot(expert[:, 0], expert[:, 1], "--", color=EXPERT_COLOUR, lw=1.0)
  images = []
  last = len(poses) - 1
  for step in drawn_steps(last):
    frame = min(start_frame + step, num_frames - 1)
    pose = poses[step]
    valid = np.asarray(scene.agent_valid[frame])
    artists = [
        ax.add_collection(
            mcollections.PolyCollection(
                _boxes(
                    np.asarray(scene.agent_xy[frame])[valid],
                    np.asarray(scene.agent_yaw[frame])[valid],
                    np.asarray(scene.agent_extent[frame])[valid, 0],
                    np.asarray(scene.agent_extent[frame])[valid, 1],
                ),
                facecolors=AGENT_COLOUR,
                edgecolors="black",
                linewidths=0.4,
            )
        ),
        ax.add_collection(
            mcollections.PolyCollection(
                _ego_box(expert[frame]),
                facecolors="none",
                edgecolors=EXPERT_COLOUR,
                linewidths=0.8,
            )
        ),
        ax.add_collection(
            mcollections.PolyCollection(
                _ego_box(pose),
                facecolors=EGO_COLOUR,
                edgecolors="black",
                linewidths=0.8,
            )
        ),
    ]
    artists += ax.plot(
        poses[: step + 1, 0], poses[: step + 1, 1], color=EGO_COLOUR, lw=1.2
    )
    text = f"{title}\nt = {step / structs.FRAME_RATE_HZ:4.1f} s"
    if step == last and stop_reason in STOP_COLOURS:
      colour = STOP_COLOURS[stop_reason]
      artists += ax.plot(
          pose[0], pose[1], "x", color=colour, ms=18, mew=3, zorder=10
      )
      text += f"  {stop_reason.upper().replace('_', ' ')}"
    artists.append(
        ax.text(0.02, 0.98, text, transform=ax.transAxes, va="top", fontsize=7)
    )
    ax.set_xlim(pose[0] - radius_m, pose[0] + radius_m)
    ax.set_ylim(pose[1] - radius_m, pose[1] + radius_m)
    images.append(animation.frame_image(fig))
    for artist in artists:
      artist.remove()
  return images


def save_gif(images: list[Image.Image], path: str, every_ms: int) -> str:
  """Writes `images` as a looping GIF, the last one held `LAST_FRAME_MS`."""
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  durations = [every_ms] * (len(images) - 1) + [LAST_FRAME_MS]
  return animation.write_gif(images, path, durations)


def plot_closed_loop_drive(
    scene, driven, start_frame, stop_reason, title, path
):
  """`closed_loop_frames` of a drive written as the GIF `path`."""
  images = closed_loop_frames(scene, driven, start_frame, stop_reason, title)
  steps = drawn_steps(len(driven))
  every = steps[1] - steps[0] if len(steps) > 1 else 1
  return save_gif(images, path, every * FRAME_MS)


def plot_open_loop_grid(panels: list[dict], path: str, columns: int = 3) -> str:
  """Predicted against expert futures on a few frames, one panel each.

  Args:
    panels: dicts with "expert" (T, 2) and "predicted" (T, 2) future
      positions in the ego frame, "agents" (N, 4, 2) agent box corners at the
      current frame (same frame) and "title".
    path: PNG to write.
    columns: panels per row.
  """
  rows = max(1, math.ceil(len(panels) / columns))
  fig = mfigure.Figure(figsize=(3.2 * columns, 3.2 * rows), dpi=100)
  backend_agg.FigureCanvasAgg(fig)
  for i, panel in enumerate(panels):
    ax = fig.add_subplot(rows, columns, i + 1)
    ax.set_aspect("equal")
    ax.add_collection(
        mcollections.PolyCollection(
            panel["agents"], facecolors=AGENT_COLOUR, edgecolors="black", lw=0.4
        )
    )
    ax.add_collection(
        mcollections.PolyCollection(
            _ego_box(np.zeros(3)),
            facecolors="none",
            edgecolors=EGO_COLOUR,  # hollow: a short plan stays visible
        )
    )
    expert, predicted = panel["expert"], panel["predicted"]
    ax.plot(
        expert[:, 0],
        expert[:, 1],
        "o-",
        color=EXPERT_COLOUR,
        ms=2,
        lw=1.0,
        label="expert",
    )
    ax.plot(
        predicted[:, 0],
        predicted[:, 1],
        "o-",
        color=EGO_COLOUR,
        ms=2,
        lw=1.0,
        label="predicted",
    )
    # A frame at the scene's end has no future to show: its panel is empty.
    both = np.concatenate([expert, predicted]).reshape(-1)
    reach = max(10.0, float(np.abs(both).max(initial=0.0)))
    ax.set_xlim(-0.3 * reach, 1.2 * reach)
    ax.set_ylim(-0.75 * reach, 0.75 * reach)
    ax.set_title(panel["title"], fontsize=8)
    ax.tick_params(labelsize=6)
    if i == 0:
      ax.legend(fontsize=6, loc="lower left")
  fig.tight_layout()
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  fig.savefig(path)
  return path
