"""Agent and ego boxes of a `Sample` as raster rectangles, one channel per frame."""

from __future__ import annotations

import jax.numpy as jnp

from avplan_jax.data import structs
from avplan_jax.pipeline.raster import raster_params as rp
from avplan_jax.pipeline.raster import raster_scanline


def box_rectangles(
    sample: structs.Sample, params: rp.RasterParams
) -> raster_scanline.Rectangles:
  """The agent and ego boxes of an unbatched sample over the raster's history.

  Args:
    sample: unbatched `Sample` with at least `params.history_frames` history
      frames (N agents).
    params: raster settings.

  Returns:
    `raster_scanline.Rectangles` of shape (N + 1, F): the agents, then the ego,
    over F = history_frames + 1 frames; invalid history entries get channel -1,
    so they leave no trace.
  """
  frames = params.history_frames + 1
  available = sample.ego_history_yaw.shape[-1]
  if available < frames:
    raise ValueError(
        f"config.raster.history_frames={params.history_frames} needs samples "
        f"with at least that many history frames, but this sample has "
        f"{available - 1} (config.data.history_frames)"
    )
  num_agents = sample.agent_xy.shape[0]
  xy = jnp.concatenate(
      [sample.agent_xy[:, :frames], sample.ego_history_xy[None, :frames]],
      axis=0,
  )
  yaw = jnp.concatenate(
      [sample.agent_yaw[:, :frames], sample.ego_history_yaw[None, :frames]],
      axis=0,
  )
  extent = jnp.concatenate([sample.agent_extent, sample.ego_extent[None]], 0)
  valid = jnp.concatenate(
      [sample.agent_valid[:, :frames], sample.ego_history_valid[None, :frames]],
      axis=0,
  )

  history = jnp.arange(frames, dtype=jnp.int32)
  is_ego = (jnp.arange(num_agents + 1) == num_agents)[:, None]
  channel = jnp.where(
      is_ego, rp.channel_index(params, "ego_0") + history, history
  )
  # Pixel rows grow downwards, so a heading's v component is -sin(yaw).
  direction = jnp.stack([jnp.cos(yaw), -jnp.sin(yaw)], axis=-1)
  half_extent = jnp.broadcast_to(
      0.5 / params.pixel_size * extent[:, None], xy.shape
  )
  return raster_scanline.Rectangles(
      centre=rp.ego_to_pixel(xy, params),
      direction=direction,
      half_extent=half_extent,
      channel=jnp.where(valid, channel, -1).astype(jnp.int32),
  )
