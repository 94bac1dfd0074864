r"""Data-scaling curves: val ADE (and closed loop) against training hours per setting.

Issue 31 §3 asks how many hours of degraded or commodity data match an hour of
AV-grade data. Each setting below (AV-grade, two range / FoV cuts of the
study's grid, two sensor profiles of configs/sensors/) trains at every size
of `HOURS` (0.25-2 h, 8x), >= 3 seeds, each run seed on its own synthetic
world (`data.world_seeds = "per_run"`, so the seeds' spread includes the
world's), evaluated in log-replay closed loop. The report fits error = a
h^-b + c per setting and reads the equivalent-hours multipliers off the fits:

  python -m experiments.sweep --config configs/sweeps/data_scaling.py:study \
      --workdir results/data_scaling
  python -m experiments.data_scaling --workdir results/data_scaling \
      --out results/data_scaling

Each size trains for its own step budget (`STEP_BUDGETS`, `train.max_steps`
with epochs set high so the cap binds), the budget the learning-curve rule
chose for that size, so every point of a curve is a planner trained to its
plateau and the curve measures data, not optimisation.
"""

from configs import sensors
from configs.sweeps import cell, make_sweep, range_fov_name

HOURS = (0.25, 0.5, 1.0, 2.0)
# SGD steps per training size, from the learning curves' rule
# (results/learning_curve/second_edition/, avplan_jax/sweeps/learning_curve.py:
# the smallest budget within 5 % of the best tried, one 4x larger tried).
# 1 h: 4800 (19,200 steps within 5 %). 0.25 h: at least 4800 (1200 steps are
# 5.2 % above 4800; 19,200 not run). 0.5 h and 2 h: 4800, the 1 h verdict, not
# measured at their size (2 h / 4800 gave 0.992 m, 1 h / 4800 1.018 m). One
# budget for every size also keeps the curve a curve of data alone.
STEP_BUDGETS = {0.25: 4800, 0.5: 4800, 1.0: 4800, 2.0: 4800}
# Enough epochs that `max_steps` always binds (4800 steps at 0.25 h are ~52
# epochs of the study preset's ~93 steps per epoch).
EPOCHS = 1000
SEEDS = (0, 1, 2)
RANGE_FOV_CUTS = ((40.0, 130.0), (20.0, 70.0))
SENSOR_PROFILES = ("dashcam", "camera_radar")


def settings() -> dict[str, dict]:
  """{setting name: its degradation overrides}, AV-grade first."""
  out = {"av_grade": {}}
  for range_m, fov_deg in RANGE_FOV_CUTS:
    out[range_fov_name(range_m, fov_deg)] = {
        "degrade__range_m": range_m,
        "degrade__fov_deg": fov_deg,
    }
  for name in SENSOR_PROFILES:
    out[name] = {
        key.replace(".", "__"): value
        for key, value in sensors.mix_overrides({name: 1.0}).items()
    }
  return out


def cell_name(setting: str, hours: float) -> str:
  return f"{setting}_{hours:g}h"


def cells() -> list[dict]:
  """The sweep's cells, every setting at every size of `HOURS` (setting outer).

  Each cell sets everything that makes it a data-scaling cell (size, step
  budget, per-run worlds, log replay, the Grain loader), so on the second edition's base config
  (`second_edition.base_config`, which sets the same fields) a cell is the
  same run as on the preset's: `av_grade_1h` is, hash for hash, the grid's
  AV-grade cell at the edition's 1 h / 4800 steps. The edition runs these
  cells as its `data_scaling` priority group, into
  results/second_edition/data_scaling/.
  """
  return [
      cell(
          cell_name(setting, hours),
          data__train_hours=hours,
          train__epochs=EPOCHS,
          train__max_steps=STEP_BUDGETS[hours],
          # Log replay only (the study's closed-loop definition).
          eval__closed_loop_agents="log_replay",
          data__world_seeds="per_run",
          # Grain, as the second edition trains (second_edition.py).
          data__loader="grain",
          **degrade,
      )
      for setting, degrade in settings().items()
      for hours in HOURS
  ]


def get_config(preset="study"):
  return make_sweep(preset, "data_scaling", cells(), seeds=SEEDS)
