"""A trained planner as a Python object: load it from its workdir, ask it to plan.

  planner = Planner.from_workdir("/tmp/run")            # latest checkpoint
  poses = planner.plan_scene("/data/val.zarr", scene=0, frame=50)  # (T, 3)
  batch_poses = planner.plan(samples)                   # (B, T, 3)

Poses are (x [m], y [m], yaw [rad]) at t+1..t+T in the sample's ego frame
(x ahead, y left), as evaluation's policies return them: the model run on the
AV-grade raster of the sample, with the headings evaluation uses.
"""

from __future__ import annotations

from typing import Optional

import jax
import numpy as np

from avplan_jax.data import structs
from avplan_jax.evaluation import policies
from avplan_jax.plots import raster_image
from avplan_jax.workflows import evaluate


class Planner:
  """A planner restored from a training run (see `from_workdir`).

  Attributes:
    config: the run's saved config.
    step: the checkpoint step restored.
    raster_params: the raster settings the model was trained with.
  """

  def __init__(self, config, model, variables, raster_params, step: int):
    self.config = config
    self.step = step
    self.raster_params = raster_params
    self._policy = jax.jit(
        policies.make_model_policy(
            model.apply, variables, raster_params, policies.headings_for(config)
        )
    )

  @classmethod
  def from_workdir(
      cls, workdir: str, checkpoint: Optional[int] = None
  ) -> "Planner":
    """The planner of a training workdir (config.json, checkpoints/).

    Args:
      workdir: the run's folder.
      checkpoint: the step to restore; None = the latest.

    Raises:
      FileNotFoundError, ValueError: as `evaluate.restore_model` (no or
        unreadable checkpoint, one not matching the saved config).
    """
    config = evaluate.load_run_config(workdir)
    model, variables, raster_params, step = evaluate.restore_model(
        config, workdir, checkpoint
    )
    return cls(config, model, variables, raster_params, step)

  def plan(self, samples: structs.Sample) -> np.ndarray:
    """Plans for one `Sample` ((T, 3) poses) or a batch ((B, T, 3))."""
    batched = np.ndim(samples.ego_pose) > 1
    if not batched:
      samples = jax.tree.map(lambda x: np.asarray(x)[None], samples)
    poses = np.asarray(self._policy(samples))
    return poses if batched else poses[0]

  def plan_scene(self, data_path: str, scene: int, frame: int) -> np.ndarray:
    """(T, 3) plan at frame `frame` of scene `scene` of an L5-layout dataset,
    seen from the logged ego pose."""
    # Imported here: the readers (zarr, protobuf) are only needed for files.
    from avplan_jax.data import datasets  # pylint: disable=g-import-not-at-top

    source = datasets.open_scene_source(data_path, self.config)
    batch = raster_image.scene_frame_sample(source, scene, frame, self.config)
    return self.plan(batch)[0]
