"""The evaluation figures are written as non-blank PNGs of the expected size."""

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from avplan_jax.data import samples as samples_lib
from avplan_jax.evaluation import influence
from avplan_jax.plots import eval_plots
from avplan_jax.plots import influence_plots
from avplan_jax.testing import scene_factory
from configs import base


def _image(path):
  image = np.asarray(Image.open(path).convert("RGB"))
  assert image.shape[0] > 100 and image.shape[1] > 100
  assert len(np.unique(image.reshape(-1, 3), axis=0)) > 5  # not blank
  return image


def test_step_error_and_outcome_plots(tmp_path):
  _image(
      eval_plots.plot_step_error(
          {
              "step_error": list(0.1 * np.arange(1, 13)),
              "ade": 0.65,
              "num_samples": 8,
          },
          str(tmp_path / "steps.png"),
      )
  )
  metrics = {
      "completed": 5,
      "collisions_front": 2,
      "collisions_side": 1,
      "collisions_rear": 0,
      "off_reference": 1,
      "num_scenes": 9,
      "scene_steps": 900,
      "simulated_steps": 700,
      "collision_rate": 3 / 900,
  }
  assert eval_plots.outcome_counts(metrics) == {
      "completed": 5,
      "front": 2,
      "side": 1,
      "rear": 0,
      "off reference": 1,
  }
  _image(
      eval_plots.plot_closed_loop_outcomes(metrics, str(tmp_path / "cl.png"))
  )


def test_influence_figures(tmp_path):
  params = influence.InfluenceParams.from_config(base.get_config().eval)
  counts = influence.zero_counts(params)
  counts = counts.replace(
      distance=counts.distance + np.array([[4], [1], [2]]),
      bearing=counts.bearing + np.array([[4], [1], [2]]),
      sector=counts.sector + np.array([[4], [1], [2]]),
  )
  metrics = influence.influence_metrics(counts, params)
  _image(
      influence_plots.plot_influence_histograms(
          metrics, str(tmp_path / "h.png")
      )
  )
  assert influence_plots.distance_labels([0.0, 10.0, 20.0]) == [
      "0-10",
      "10-20",
      ">=20",
  ]

  scene = scene_factory.straight_road_scene(num_agents=3)
  shape = samples_lib.SampleShape(1, 12, 4, 2, 1)
  sample = jax.device_get(
      jax.tree.map(
          lambda x: x[0],
          samples_lib.samples_at_frames(scene, jnp.array([0]), shape),
      )
  )
  _image(
      influence_plots.plot_sample_influence(
          sample,
          np.array([0.3, 0.05, 0.0, 0.0]),
          str(tmp_path / "s.png"),
          title="sample",
      )
  )
