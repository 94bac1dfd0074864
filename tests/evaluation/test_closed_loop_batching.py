"""A scene's closed-loop outcome depends on neither its batch nor its queue slot.

One planner (a tiny model's fixed weights) drives the same 12 synthetic
validation scenes, with log-replayed and with reactive agents: one at a time,
all 12 in one batch, as the evaluation's queue of 4 slots refilled from the
scene loader (`eval.closed_loop_batch`), and in reverse order in batches of 5
(other companions, other slots, a padded last batch). Each scene must stop for
the same reason at the same step every time.
"""

import jax
import numpy as np
import pytest

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.evaluation import closed_loop
from avplan_jax.evaluation import policies
from avplan_jax.evaluation import reactive_agents
from avplan_jax.evaluation import scene_batching
from avplan_jax.model import planner
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.workflows import provision
from tests import planner_weights
from tests import training_fixtures

NUM_SCENES = 12
# XLA on CPU is not bitwise across batch sizes (it may order a reduction
# differently), so a pose can differ by float rounding (~1e-6 m). That flips a
# scene's stop only if at some step it is within that distance of a threshold
# (its deviation at max_deviation_m, two boxes grazing): over these 12 scenes x
# <= 63 steps at most one such coincidence is allowed per batching. Two or
# more point at a real dependence on the batch, which no rounding explains.
# (At the time of writing none flipped: every batching gave the same stops.)
MAX_FLIPPED_SCENES = 1


@pytest.fixture(scope="module")
def validation(tmp_path_factory):
  """(config, the 12 validation scenes unbatched, policy, params)."""
  config = apply_overrides(
      training_fixtures.tiny_config(),
      {
          "data.root": str(tmp_path_factory.mktemp("batching")),
          "data.val_hours": NUM_SCENES / 144,  # 1 h = 144 scenes
          "eval.closed_loop_batch": NUM_SCENES,
          # Scenes cut to 6.4 s and their nearest tracks and lanes, so that
          # 12 rollouts one at a time take a minute or two; long enough for
          # the scenes to stop at many different steps.
          "data.max_scene_frames": 64,
          "data.max_scene_agents": 96,
          "data.max_scene_lanes": 192,
          # With these weights, at 0.5 m (0.8 m) every scene stops off the
          # reference at step 4 (7); at 1.0 m they stop by collision or run
          # to the end, at 6 different steps.
          "eval.max_deviation_m": 1.0,
      },
  )
  (batch,) = list(provision.validation_scenes(config).epoch(0))
  assert np.asarray(batch.valid).all()
  scenes = [
      jax.tree.map(lambda x, i=i: np.asarray(x)[i], batch.data)
      for i in range(NUM_SCENES)
  ]
  model = planner.planner_from_config(config)
  raster = rasterize.RasterParams.from_config(config.raster)
  width, height = raster.raster_size
  variables = planner_weights.random_variables(
      model, (1, height, width, rasterize.num_channels(raster)), seed=0
  )
  policy = policies.make_model_policy(
      model.apply, variables, raster, headings=policies.headings_for(config)
  )
  params = closed_loop.ClosedLoopParams.from_config(
      config, batch.data.ego_yaw.shape[-1]
  )
  return config, scenes, policy, params


# Distance driven may differ by float rounding only where the stop is the same.
DISTANCE_TOLERANCE_M = 1e-3
# Distinct stop steps among the 12 scenes, so that a dependence would show
# (reactive agents brake for this slow ego: most scenes run to the end).
MIN_DISTINCT_STEPS = {"log_replay": 6, "reactive": 2}


def _stops(outcomes) -> dict[int, tuple[str, int, float]]:
  return {
      o["scene_index"]: (o["stop_reason"], o["steps"], o["distance_m"])
      for o in outcomes
  }


@pytest.mark.parametrize("agents", ["log_replay", "reactive"])
def test_closed_loop_stops_do_not_depend_on_the_batch(
    validation, agents, capsys
):
  config, scenes, policy, params = validation
  if agents == "reactive":
    params = params._replace(
        reactive=reactive_agents.ReactiveParams.from_config(config.eval)
    )
  indices = [int(s.scene_index) for s in scenes]

  def in_batches(order, size, queue_batches=1):
    listed = [scenes[i] for i in order]
    return _stops(
        closed_loop.simulate(
            policy,
            scene_batching.batches(listed, size),
            params,
            queue_batches=queue_batches,
        )[0]
    )

  queue_config = apply_overrides(config, {"eval.closed_loop_batch": 4})
  loader = provision.validation_scenes(queue_config)
  runs = {
      "batch of 1": in_batches(range(NUM_SCENES), 1),
      "batch of 12": in_batches(range(NUM_SCENES), NUM_SCENES),
      # The evaluation's path: loader batches of 4, one refilled queue.
      "queue of 4 slots": _stops(
          closed_loop.simulate(
              policy,
              ((b.data, b.valid) for b in loader.epoch(0)),
              params,
              num_batches=loader.steps_per_epoch,
          )[0]
      ),
      "reversed, 5 slots": in_batches(range(NUM_SCENES)[::-1], 5, 8),
  }
  reference = runs["batch of 1"]
  assert sorted(reference) == sorted(indices)
  # The scenes stop for different reasons at many steps, so a dependence on
  # the batch would show.
  reasons = {reason for reason, _, _ in reference.values()}
  assert len(reasons) >= 2, reference
  steps = {step for _, step, _ in reference.values()}
  assert len(steps) >= MIN_DISTINCT_STEPS[agents], reference
  flipped = {
      name: sorted(i for i in indices if stops[i][:2] != reference[i][:2])
      for name, stops in runs.items()
  }
  with capsys.disabled():  # how many flipped, also when within tolerance
    print(
        f"\n{agents}: closed-loop stops differing from batch of 1 (of "
        f"{NUM_SCENES} scenes): "
        + ", ".join(f"{name} {len(f)}" for name, f in flipped.items())
        + "; batch of 1 stops: "
        + str(sorted(stop[:2] for stop in reference.values()))
    )
  for name, scenes_flipped in flipped.items():
    assert len(scenes_flipped) <= MAX_FLIPPED_SCENES, (
        name,
        {i: (reference[i], runs[name][i]) for i in scenes_flipped},
    )
    for i in set(indices) - set(scenes_flipped):
      assert runs[name][i][2] == pytest.approx(
          reference[i][2], abs=DISTANCE_TOLERANCE_M
      ), (name, i)
