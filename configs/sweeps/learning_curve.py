r"""Learning curves: AV-grade (and 20 m / 70 deg) over training hours x SGD steps.

The study's scale (3 epochs on 0.25 h, 279 steps) left a planner that cannot
drive; this sweep measures where val ADE and closed-loop completion stop
improving, so the second edition's scale is chosen by the rule fixed in
`avplan_jax/sweeps/learning_curve.py` (smallest step budget within 5 % of the
best budget tried for a size, the best tried at least 4x larger).

Each cell trains `data.train_hours` hours for exactly `STEP_BUDGETS` SGD steps
(`train.max_steps`, with epochs set high so the cap binds; the warmup-cosine
schedule spans the capped count, so every budget has its own full schedule).

  python -m experiments.sweep --config configs/sweeps/learning_curve.py:study \
      --workdir results/learning_curve --seed 0
"""

from configs.sweeps import cell, make_sweep

HOURS = (0.25, 0.5, 1.0, 2.0)
STEP_BUDGETS = (300, 1200, 4800)
# Enough epochs that `max_steps` always binds: 4800 steps at 0.25 h is ~52
# epochs of the study preset's ~93 steps per epoch.
EPOCHS = 1000
SEEDS = (0, 1)


def cell_name(setting: str, hours: float, steps: int) -> str:
  return f"{setting}_{hours:g}h_{steps}steps"


def get_config(preset="study"):
  cells = []
  for setting, degrade in (
      ("av_grade", {}),
      (
          "range_20m_fov_70",
          {"degrade__range_m": 20.0, "degrade__fov_deg": 70.0},
      ),
  ):
    for hours in HOURS:
      for steps in STEP_BUDGETS:
        cells.append(
            cell(
                cell_name(setting, hours, steps),
                data__train_hours=hours,
                train__epochs=EPOCHS,
                train__max_steps=steps,
                # Log replay only (the study's closed-loop definition): the
                # curves choose a scale, reactive agents add time, not a choice.
                eval__closed_loop_agents="log_replay",
                # Second edition: each run seed trains on its own synthetic
                # world, so the seed-to-seed spread includes the world's.
                data__world_seeds="per_run",
                # Grain, as the second edition trains (second_edition.py), so
                # the curves' AV-grade cells are the edition's runs.
                data__loader="grain",
                **degrade,
            )
        )
  cells.extend(longer_budget_checks())
  cells.extend(finetune_checks())
  return make_sweep(preset, "learning_curve", cells, seeds=SEEDS)


# The rule judges a budget against one at least 4x larger; at 1 h, 4800 steps
# beat 1200 by more than 5 %, so 1 h needs 19,200 steps tried (AV-grade only).
LONGER_BUDGET_HOURS = 1.0
LONGER_BUDGET_STEPS = 19200


def longer_budget_checks():
  """AV-grade at 1 h and 19,200 steps: the budget that judges 4800."""
  return [
      cell(
          cell_name("av_grade", LONGER_BUDGET_HOURS, LONGER_BUDGET_STEPS),
          data__train_hours=LONGER_BUDGET_HOURS,
          train__epochs=EPOCHS,
          train__max_steps=LONGER_BUDGET_STEPS,
          eval__closed_loop_agents="log_replay",
          data__world_seeds="per_run",
          data__loader="grain",
      )
  ]


# Fine-tuning at the curves' scale: the paper's ratio (a tenth of the training
# set, 2 epochs, lr / 10) on top of the 20 m / 70 deg base, to show whether
# fine-tuning still moves loss and val ADE when the base trains 1200 steps.
FINETUNE_CHECK_HOURS = 1.0
FINETUNE_CHECK_STEPS = 1200


def finetune_checks():
  """The fine-tuned twin of the 20 m / 70 deg cell at 1 h, 1200 steps."""
  return [
      cell(
          cell_name(
              "range_20m_fov_70", FINETUNE_CHECK_HOURS, FINETUNE_CHECK_STEPS
          )
          + "_ft",
          data__train_hours=FINETUNE_CHECK_HOURS,
          train__epochs=EPOCHS,
          train__max_steps=FINETUNE_CHECK_STEPS,
          eval__closed_loop_agents="log_replay",
          data__world_seeds="per_run",
          data__loader="grain",
          degrade__range_m=20.0,
          degrade__fov_deg=70.0,
          finetune__enabled=True,
      )
  ]
