"""The data-scaling sweep's cells: settings, sizes, seeds, step budgets."""

import math

from avplan_jax.sweeps import plan
from avplan_jax.sweeps import run_groups
from configs.sweeps import data_scaling


def _runs():
  return plan.expand(data_scaling.get_config("study"))


def test_every_setting_trains_at_every_size_with_its_step_budget():
  config = data_scaling.get_config("study")
  names = [c["name"] for c in config.sweep.cells]
  assert len(names) == len(set(names))
  settings = data_scaling.settings()
  assert list(settings)[0] == "av_grade"
  assert {"range_40m_fov_130", "range_20m_fov_70", "dashcam"} <= set(settings)
  assert len(data_scaling.SENSOR_PROFILES) >= 2
  assert names == [
      data_scaling.cell_name(s, h) for s in settings for h in data_scaling.HOURS
  ]
  assert set(data_scaling.STEP_BUDGETS) == set(data_scaling.HOURS)


def test_sizes_span_eightfold_at_four_or_more_and_seeds_are_three_or_more():
  hours = data_scaling.HOURS
  assert len(hours) >= 4 and max(hours) / min(hours) >= 8
  assert len(data_scaling.get_config("study").sweep.seeds) >= 3


def test_each_run_trains_its_size_for_its_budget_on_its_own_world():
  runs = _runs()
  settings = {}
  for run in runs:
    c = run.config
    hours = c.data.train_hours
    assert c.train.max_steps == data_scaling.STEP_BUDGETS[hours]
    # The cap binds: the epochs' steps are far above it.
    assert c.train.epochs * hours * 36000 / c.data.frame_stride > (
        c.train.max_steps * c.train.batch_size
    )
    assert c.data.world_seeds == "per_run"
    assert c.eval.closed_loop_agents == "log_replay"
    assert not c.finetune.enabled
    setting = run_groups.setting_of(
        {"run": run.name, "config": c.to_dict()}
    ).perception
    settings.setdefault(run.cell.rsplit("_", 1)[0], set()).add(setting)
  # One perception per setting name, and five different ones.
  assert all(len(p) == 1 for p in settings.values())
  perceptions = {next(iter(p)) for p in settings.values()}
  assert len(perceptions) == len(data_scaling.settings())
  av = next(iter(settings["av_grade"]))
  assert av.is_av_grade
  cut = next(iter(settings["range_20m_fov_70"]))
  assert (cut.range_m, cut.fov_deg) == (20.0, 70.0)
  dashcam = next(iter(settings["dashcam"]))
  assert dashcam.fleet == (("dashcam", 1.0),) and dashcam.range_m == math.inf
