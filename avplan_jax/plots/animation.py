"""Pictures of a scene of an L5-layout dataset: one PNG, PNG frames or a GIF.

Drawn from what is on disk (the zarr and `road_map.json`, read by
`plots.scene_animation.load_scene` into a `SceneView`), so it shows what
every consumer of the data sees: lanes (grey) with stop lines coloured by their
light's lit face, crosswalks (white), agents as boxes coloured by class (rows
failing the label filter hollow), the ego (red) and its future path over the
next seconds. World frame, north up, centred on the ego. A synthetic dataset
also shows its buildings (the city blocks that hide what lies behind them),
rebuilt from the city's seed in `synthetic.json`.
"""

from __future__ import annotations

import dataclasses
import io
import os

# Figures are drawn on an Agg canvas directly (no pyplot, no display needed).
from matplotlib import collections as mcollections
from matplotlib import figure as mfigure
from matplotlib.backends import backend_agg
import numpy as np
from PIL import Image

from avplan_jax import host_geometry
from avplan_jax.data import l5_format
from avplan_jax.data import road_map as rm
from avplan_jax.data import structs

_L = structs.L5_LABEL_INDEX
CLASS_COLOURS = {
    _L["CAR"]: "#2b6cb0",
    _L["VAN"]: "#2c9ab0",
    _L["TRUCK"]: "#6b46c1",
    _L["BUS"]: "#b7791f",
    _L["CYCLIST"]: "#2f855a",
    _L["BICYCLE"]: "#2f855a",
    _L["PEDESTRIAN"]: "#dd6b20",
}
OTHER_COLOUR = "#718096"
LIGHT_COLOURS = {"red": "#e53e3e", "yellow": "#ecc94b", "green": "#38a169"}
EGO_COLOUR = "#c53030"
FUTURE_S = 3.0


@dataclasses.dataclass
class SceneView:
  """The records of one scene (frames F; agent and face rows per frame)."""

  frames: np.ndarray
  agents: list  # F arrays of AGENT_DTYPE rows
  faces: list  # F arrays of TL_FACE_DTYPE rows
  road_map: rm.RoadMap
  # (NB, 4, 2) building footprints [m]; none for data without a city seed.
  buildings: np.ndarray = dataclasses.field(
      default_factory=lambda: np.zeros((0, 4, 2))
  )


def _lit_colours(view: SceneView, frame: int) -> dict[str, str]:
  """Light id -> colour of its lit face at `frame` (lights in view only)."""
  lights = view.road_map.light_by_id()
  rows = view.faces[frame]
  lit = rows[rows["traffic_light_face_status"][:, l5_format.FACE_ACTIVE] > 0.5]
  out = {}
  for face, light in zip(lit["face_id"], lit["traffic_light_id"]):
    if light in lights and face in lights[light].face_colours:
      out[str(light)] = lights[light].face_colours[face]
  return out


def _draw_map(ax, view: SceneView, centre: np.ndarray, radius: float) -> None:
  near = lambda pts: (np.abs(pts - centre) < radius + 30.0).all(axis=1).any()
  # A block spans more than the view: near when its box overlaps the view.
  overlaps = lambda pts: (
      (pts.min(axis=0) < centre + radius + 30.0).all()
      & (pts.max(axis=0) > centre - radius - 30.0).all()
  )
  ax.add_collection(
      mcollections.PolyCollection(
          [b for b in view.buildings if overlaps(b)],
          facecolors="#e8e1d4",
          edgecolors="#b8ab94",
          linewidths=0.5,
          zorder=-1,
      )
  )
  lanes = [
      np.concatenate([l.left, l.right[::-1]])
      for l in view.road_map.lanes
      if near(l.left)
  ]
  ax.add_collection(
      mcollections.PolyCollection(
          lanes,
          facecolors="#d9d9d9",
          edgecolors="#bdbdbd",
          linewidths=0.3,
          zorder=0,
      )
  )
  walks = [c.polygon for c in view.road_map.crosswalks if near(c.polygon)]
  ax.add_collection(
      mcollections.PolyCollection(
          walks,
          facecolors="white",
          edgecolors="#a0a0a0",
          linewidths=0.4,
          hatch="|||",
          zorder=1,
      )
  )


def _draw_lights(ax, view: SceneView, frame: int, centre, radius) -> list:
  colours = _lit_colours(view, frame)
  segments, segment_colours = [], []
  for lane in view.road_map.lanes:
    for light in lane.light_ids:
      if (
          light in colours
          and (np.abs(lane.left[-1] - centre) < radius + 10).all()
      ):
        segments.append([lane.left[-1], lane.right[-1]])
        segment_colours.append(LIGHT_COLOURS[colours[light]])
  collection = mcollections.LineCollection(
      segments, colors=segment_colours, linewidths=2.5, zorder=2
  )
  ax.add_collection(collection)
  return [collection]


def _draw_agents(ax, view: SceneView, frame: int, centre, radius) -> list:
  rows = view.agents[frame]
  near = (np.abs(rows["centroid"] - centre) < radius + 10).all(axis=1)
  rows = rows[near]
  corners = host_geometry.box_corners_np(
      rows["centroid"],
      rows["yaw"].astype(np.float64),
      rows["extent"][:, 0],
      rows["extent"][:, 1],
  )
  probs = rows["label_probabilities"]
  kept = probs[:, structs.L5_KEPT_LABELS].sum(axis=1) > 0.5
  colours = [CLASS_COLOURS.get(int(l), OTHER_COLOUR) for l in probs.argmax(1)]
  faces = [c if k else "none" for c, k in zip(colours, kept)]
  collection = mcollections.PolyCollection(
      corners, facecolors=faces, edgecolors=colours, linewidths=0.6, zorder=3
  )
  ax.add_collection(collection)
  return [collection]


def _draw_ego(ax, view: SceneView, frame: int) -> list:
  xy = view.frames["ego_translation"][:, :2]
  rotation = view.frames["ego_rotation"]
  yaw = np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0])
  ego = host_geometry.box_corners_np(
      xy[frame],
      yaw[frame],
      np.float64(structs.EGO_LENGTH_M),
      np.float64(structs.EGO_WIDTH_M),
  )
  horizon = frame + 1 + int(FUTURE_S * structs.FRAME_RATE_HZ)
  future = xy[frame:horizon]
  artists = [
      ax.add_collection(
          mcollections.PolyCollection(
              [ego],
              facecolors=EGO_COLOUR,
              edgecolors="black",
              linewidths=0.8,
              zorder=5,
          )
      )
  ]
  artists += ax.plot(
      future[:, 0], future[:, 1], color=EGO_COLOUR, lw=1.5, zorder=4
  )
  artists += ax.plot(
      future[1::10, 0],
      future[1::10, 1],
      "o",
      ms=2.5,
      color=EGO_COLOUR,
      zorder=4,
  )
  return artists


def square_figure(size_px: int):
  """A (figure, axes) pair of `size_px` square pixels, equal aspect, no axes:
  the canvas of every animation frame (here and in `rollout_plots`)."""
  fig = mfigure.Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
  backend_agg.FigureCanvasAgg(fig)
  ax = fig.add_axes([0, 0, 1, 1])
  ax.set_aspect("equal")
  ax.set_axis_off()
  return fig, ax


def frame_image(fig) -> Image.Image:
  """The figure as it is drawn now, an RGB image."""
  buffer = io.BytesIO()
  fig.savefig(buffer, format="png")
  return Image.open(buffer).convert("RGB")


def write_gif(images, path: str, duration, optimize: bool = False) -> str:
  """Writes `images` as a looping GIF of 48-colour palettes; `duration` in ms,
  one for all frames or one per frame. Returns `path`."""
  palette = [
      im.convert("P", palette=Image.Palette.ADAPTIVE, colors=48)
      for im in images
  ]
  palette[0].save(
      path,
      save_all=True,
      append_images=palette[1:],
      loop=0,
      duration=duration,
      optimize=optimize,
  )
  return path


def render_frames(
    view: SceneView,
    frames,
    radius_m: float = 50.0,
    size_px: int = 360,
    follow: bool = True,
) -> list[Image.Image]:
  """RGB images of `frames` (indices), each centred on the ego."""
  fig, ax = square_figure(size_px)
  start = view.frames["ego_translation"][frames[0], :2]
  _draw_map(
      ax,
      view,
      start,
      radius_m
      + (
          0.0
          if not follow
          else float(
              np.ptp(view.frames["ego_translation"][:, :2], axis=0).max()
          )
      ),
  )
  images = []
  for frame in frames:
    centre = view.frames["ego_translation"][frame, :2] if follow else start
    ax.set_xlim(centre[0] - radius_m, centre[0] + radius_m)
    ax.set_ylim(centre[1] - radius_m, centre[1] + radius_m)
    artists = (
        _draw_lights(ax, view, frame, centre, radius_m)
        + _draw_agents(ax, view, frame, centre, radius_m)
        + _draw_ego(ax, view, frame)
    )
    text = ax.text(
        0.02,
        0.97,
        f"t = {frame / structs.FRAME_RATE_HZ:4.1f} s",
        transform=ax.transAxes,
        va="top",
        fontsize=8,
        zorder=6,
    )
    images.append(frame_image(fig))
    for artist in artists + [text]:
      artist.remove()
  return images


OUTPUT_KINDS = {".png": "png", ".gif": "gif", "": "folder"}


def output_kind(out: str) -> str:
  """ "png" (one frame), "gif" (animation) or "folder" (PNG frames) for an
  output path, by its suffix: .png, .gif, or none (or an existing folder).

  Raises:
    ValueError: any other suffix (naming it), so that `x.jpg` never becomes a
      folder.
  """
  if os.path.isdir(out):
    return "folder"
  suffix = os.path.splitext(out.rstrip(os.sep))[1].lower()
  if suffix not in OUTPUT_KINDS:
    raise ValueError(
        f"{out}: cannot write a {suffix!r} file; the output is decided by the "
        "suffix: .png (one frame), .gif (animation) or no suffix (a folder of "
        "PNG frames)"
    )
  return OUTPUT_KINDS[suffix]


def save(
    view: SceneView,
    out: str,
    frame: int = 0,
    every: int = 5,
    radius_m: float = 50.0,
    size_px: int = 360,
) -> list[str]:
  """Writes `out`: a .png of `frame`, a .gif of every `every`-th frame, or a
  folder of PNG frames (a path without suffix; see `output_kind`). Returns the
  files written."""
  kind = output_kind(out)
  if kind == "png":
    if not 0 <= frame < len(view.frames):
      raise ValueError(f"frame {frame} out of range [0, {len(view.frames)})")
    render_frames(view, [frame], radius_m, size_px)[0].save(out)
    return [out]
  frames = list(range(0, len(view.frames), every))
  images = render_frames(view, frames, radius_m, size_px)
  if kind == "gif":
    every_ms = int(1000 * every / structs.FRAME_RATE_HZ / 2)
    return [write_gif(images, out, every_ms, optimize=True)]
  os.makedirs(out, exist_ok=True)
  paths = []
  for frame, image in zip(frames, images):
    paths.append(os.path.join(out, f"frame_{frame:04d}.png"))
    image.save(paths[-1])
  return paths
