"""The evaluation's pictures: which scenes are drawn, and the drawings."""

import numpy as np
from PIL import Image

from avplan_jax.data import samples as samples_lib
from avplan_jax.plots import eval_pictures
from avplan_jax.plots import rollout_plots
from avplan_jax.testing import scene_factory
from configs import base


def record(index, reason, deviation, steps=10):
  return {
      "scene_index": index,
      "stop_reason": reason,
      "max_deviation_m": deviation,
      "steps": steps,
  }


def test_the_worst_scene_then_the_typical_ones():
  records = [
      record(0, "end", 0.2),
      record(1, "off_reference", 4.1),
      record(2, "collision", 0.9),
      record(3, "end", 0.5),
      record(4, "end", 3.0),
  ]
  # A collision is worse than straying; typical: nearest the median 0.9.
  assert eval_pictures.chosen_scenes(records, typical=2) == [
      (2, "worst"),
      (3, "typical"),
      (0, "typical"),
  ]
  assert eval_pictures.chosen_scenes([]) == []


def test_drawn_steps_keep_the_start_and_the_end():
  assert rollout_plots.drawn_steps(3) == [0, 1, 2, 3]
  steps = rollout_plots.drawn_steps(200, max_frames=60)
  assert steps[0] == 0 and steps[-1] == 200 and len(steps) <= 62


def test_closed_loop_gif_and_open_loop_grid(tmp_path):
  scene = scene_factory.straight_road_scene(num_frames=20)
  # The ego drifting left of the expert, from frame 2.
  driven = np.stack(
      [
          np.asarray(scene.ego_xy[3:12, 0]),
          0.3 * np.arange(1, 10),
          0 * np.arange(9),
      ],
      axis=1,
  ).astype(np.float32)
  path = rollout_plots.plot_closed_loop_drive(
      scene, driven, 2, "off_reference", "worst", str(tmp_path / "a.gif")
  )
  with Image.open(path) as gif:
    assert gif.format == "GIF" and gif.n_frames == 10
  config = base.get_config()
  shape = samples_lib.SampleShape.from_config(config.data)
  batch = samples_lib.samples_at_frames(scene, np.array([2, 5, 8]), shape)
  predicted = np.zeros(batch.ego_future_xy.shape[:2] + (3,), np.float32)
  panels = eval_pictures.open_loop_panels(
      batch, predicted, np.array([True, False, True])
  )
  assert [p["title"] for p in panels] == ["scene 0 frame 2", "scene 0 frame 8"]
  assert panels[0]["agents"].shape[1:] == (4, 2)
  grid = rollout_plots.plot_open_loop_grid(panels, str(tmp_path / "g.png"))
  assert Image.open(grid).size[0] > 0
