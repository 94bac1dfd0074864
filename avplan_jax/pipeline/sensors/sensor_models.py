"""A commodity sensor's view of a training sample: every error model in order.

`sense_sample(sample, params, seed)` turns AV-grade tracks into what a sensor
of profile `params` (`sensor_params.SensorParams`) and its tracker would have
reported:

1. latency (`sensor_tracking.lag`): tracks lag the truth;
2. fragmentation (`sensor_tracking.fragment`): id switches split tracks;
3. missed detections (`sensor_detection`): field of view, range and a
   detection chance falling with distance, decided on the lagged positions;
4. position, heading and size errors (`sensor_noise`) on what remains, keyed
   by the (fragment) ids, so an id switch redraws a track's bias;
5. false positives (`sensor_ghosts`) in the free slots.

Slots left without a history observation become padding after steps 1 and 3
(`sensor_slots.clear_unseen`). The ego, the map and every other field are left
alone. With the identity profile every step is an all-false `jnp.where`, so
the output equals the input bitwise (tests/pipeline/test_sensor_models.py).

How each error model's draws are keyed: `_sense_one`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import sensor_detection
from avplan_jax.pipeline.sensors import sensor_ghosts
from avplan_jax.pipeline.sensors import sensor_noise
from avplan_jax.pipeline.sensors import sensor_slots
from avplan_jax.pipeline.sensors import sensor_timeline as timeline
from avplan_jax.pipeline.sensors import sensor_tracking
from avplan_jax.pipeline.sensors.sensor_params import SensorParams


def _sense_one(sample: structs.Sample, params: SensorParams, seed):
  """`sense_sample` of one unbatched sample.

  Draws are keyed by (seed, scene, track id[, scene frame]) as the study's
  degradation is (`degrade.track_keys`), with one stream per error model.
  """
  scene = sample.scene_index
  tracks, view = timeline.to_tracks(sample)
  tracks = sensor_slots.clear_unseen(sensor_tracking.lag(tracks, params), view)
  tracks = sensor_tracking.fragment(tracks, view, seed, scene, params)
  removed = sensor_detection.missed(tracks, view, seed, scene, params)
  tracks = sensor_slots.clear_unseen(
      sensor_detection.remove(tracks, removed), view
  )
  tracks = sensor_noise.position_error(tracks, view, seed, scene, params)
  tracks = sensor_noise.heading_error(tracks, view, seed, scene, params)
  tracks = sensor_noise.size_error(tracks, seed, scene, params)
  tracks = sensor_ghosts.add_ghosts(tracks, view, seed, scene, params)
  return timeline.with_tracks(sample, tracks)


@jax.jit
def sense_sample(
    sample: structs.Sample, params: SensorParams, seed
) -> structs.Sample:
  """The sample as a sensor of profile `params` would have seen it.

  Jitted with the params traced (one compilation for every profile; a mixed
  fleet passes per-sample params, see `fleet_mix.sense_batch`).

  Args:
    sample: `Sample` with any leading batch dimensions (...).
    params: the profile; its leaves are () or, to give each sample its own
      profile, (...) like the batch.
    seed: () int keying the draws with (scene_index, track_id).

  Returns:
    The sensed `Sample`, same shapes; bitwise the input for the identity
    profile.
  """
  batch_shape = jnp.shape(sample.scene_index)
  flat = jax.tree.map(
      lambda x: x.reshape((-1,) + x.shape[len(batch_shape) :]), sample
  )
  size = flat.scene_index.shape[0] if batch_shape else None
  if size is None:
    return _sense_one(sample, params, seed)
  flat_params = jax.tree.map(
      lambda p: jnp.broadcast_to(
          jnp.asarray(p, jnp.float32), batch_shape
      ).reshape(-1),
      params,
  )
  out = jax.vmap(_sense_one, in_axes=(0, 0, None))(flat, flat_params, seed)
  return jax.tree.map(lambda x: x.reshape(batch_shape + x.shape[1:]), out)
