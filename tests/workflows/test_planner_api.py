"""The planner API: a workdir's checkpoint planning for scenes and samples."""

import jax
import numpy as np
import pytest

from avplan_jax.evaluation import policies
from avplan_jax.plots import raster_image
from avplan_jax.workflows import evaluate
from avplan_jax.workflows import planner_api
from tests.workflows import test_evaluate


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  return test_evaluate.make_workdir(tmp_path_factory.mktemp("planner_api"))


def test_plans_a_scene_frame_as_evaluation_does(workdir):
  planner = planner_api.Planner.from_workdir(workdir)
  assert planner.step == test_evaluate.STEP
  poses = planner.plan_scene(test_evaluate.REAL_SCENE, 0, 50)
  future = planner.config.data.future_frames
  assert poses.shape == (future, 3) and np.isfinite(poses).all()
  # The same numbers as evaluation's policy on the same sample.
  from avplan_jax.data import datasets

  config = planner.config
  source = datasets.open_scene_source(test_evaluate.REAL_SCENE, config)
  batch = raster_image.scene_frame_sample(source, 0, 50, config)
  model, variables, params, _ = evaluate.restore_model(config, workdir)
  policy = policies.make_model_policy(
      model.apply, variables, params, policies.headings_for(config)
  )
  np.testing.assert_allclose(poses, np.asarray(policy(batch))[0], atol=1e-6)
  # One sample or a batch of them.
  one = jax.tree.map(lambda x: np.asarray(x)[0], batch)
  np.testing.assert_array_equal(planner.plan(one), poses)
  assert planner.plan(batch).shape == (1, future, 3)


def test_a_missing_checkpoint_is_named(workdir):
  with pytest.raises(FileNotFoundError, match="no checkpoint of step 99"):
    planner_api.Planner.from_workdir(workdir, checkpoint=99)
