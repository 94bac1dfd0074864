r"""The study's second edition (issue 31 §2): one scale, 5 seeds, priority groups.

  python -m experiments.study --plan second_edition --workdir /tmp/e2 \
      --budget_hours 24 --dry_run        # what runs, what is cut, how long

The first edition's six experiments (`study_plan.parts`) with: one scale for
every cell, `SCALE` (training hours and SGD steps, epochs set so
`train.max_steps` binds, as in `learning_curve.py`), which the learning curves'
verdict sets; `SEEDS` (5) for every cell, each run seed on its own training
world (`data.world_seeds="per_run"`); log replay as the closed-loop
definition; the second edition's verdict criteria (`CRITERIA_EDITION`);
quantity vs quality both ways (`quantity_quality.py`: equal epochs, so 10x
data gets 10x steps, and equal steps); fine-tuned twins at the paper's ratio
(a tenth of the training set, 2 epochs, lr / 10: `configs/base.py`).

Cells come in the issue's priority groups (`PRIORITY`, highest first), so a
budget that cannot hold them all cuts whole groups, never seeds
(`avplan_jax/sweeps/budget.py`). Rows go under `RESULTS`, beside the first
edition's (results/<sweep>/), whose rows share these cell names; one sweep
alone: `experiments.sweep --config configs/sweeps/second_edition.py:SWEEP`.
"""

from typing import NamedTuple

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.sweeps import parts as study
from configs import presets
from configs.sweeps import (
    data_scaling,
    geometric,
    influence,
    make_sweep,
    quality_grid,
    quantity_quality,
    range_fov_name,
)


class Scale(NamedTuple):
  """Training-data size and SGD steps of every base model of the edition."""

  train_hours: float
  steps: int


# The learning curves' verdict (results/learning_curve/second_edition/,
# learning_curve.md "The rule's verdict"): at 1 h the rule picks 4800 steps
# (19,200 steps gave val ADE 1.016 m against 4800's 1.018, within 5 %; 1200
# gave 1.18 / 1.23). 0.25 h and 2 h have no verdict yet (their 19,200-step
# runs were not made), and no size fits the whole plan in the budget, so the
# size is the only one with a verdict: 1 h; the budget cuts whole groups
# (`budget.py`). 2 h would also train 4800 steps if its rule read so, but its
# 10x cells need 20 h worlds per seed (~36 GB for 5 seeds).
SCALE = Scale(train_hours=1.0, steps=4800)
# Enough epochs that `train.max_steps` always binds (1 h at the study preset's
# frame stride and batch is ~375 steps per epoch; 0.25 h ~93).
EPOCHS = 1000
SEEDS = (0, 1, 2, 3, 4)
# The verdict criteria of this edition (`avplan_jax/sweeps/findings.py`),
# fixed here so a later edition of the criteria does not change these rows.
CRITERIA_EDITION = 2
RESULTS = "results/second_edition"
BASE_PRESET = "study"

# The priority groups, highest first (issue 31, "Budget and order"): a budget
# cuts the last first. The cut order ranks the six checks of §2
# (range_fov ... grid_rest below, in its order); the data-scaling curves (§3)
# and the 40 m / 70 deg check (§2's last bullet) are further asks of the same
# issue, placed among them.
PRIORITY = (
    "range_fov",  # the grid's full-range row and 360-deg column
    # Quantity vs quality in two groups, so the affordable protocol survives a
    # budget the other breaks: 10x data at the 1x cells' SGD steps (diversity
    # alone, with 1x AV-grade, whose model the grid's AV-grade cell trains),
    # then the paper's equal epochs (10x the steps: ~5x the first's cost).
    "quantity_equal_steps",
    "quantity_paper",
    "finetune",  # the fine-tuned twins of the range_fov cells
    # The curves answer the question of the paper's title (hours of which
    # data match an AV-grade hour), which no peer reports and the README's
    # results section is to show, so they come before the first edition's
    # weaker checks; they come after the three the issue ranks first, whose
    # verdicts the edition exists to resolve. Their 1 h AV-grade runs are
    # range_fov's rows (borrowed).
    "data_scaling",
    "geometric",
    "influence",
    # Three cells of the grid's rest that the issue asks about by name (a
    # finding of its own if it holds): ahead of the other grid cells, behind
    # the paper's checks, since it follows up one exploratory contrast.
    "narrow_fov",
    "grid_rest",  # the other grid cells, each with its fine-tuned twin
)
# The narrow_fov group: 40 m / 70 deg and the range neighbours the first
# edition found it worse than, seed for seed (results/quality_grid/
# contrasts.txt, "Range neighbours at each FoV": +0.26 m against 20 m / 70 deg,
# +0.32 m against 60 m / 70 deg), each with its fine-tuned twin (fine-tuning
# removed part of the gap).
NARROW_FOV_CELLS = (
    range_fov_name(40.0, 70.0),
    range_fov_name(20.0, 70.0),
    range_fov_name(60.0, 70.0),
)


def base_config(preset=BASE_PRESET, scale=SCALE):
  """The preset's config at `scale`, with the edition's data and closed loop."""
  return apply_overrides(
      presets.get(preset),
      {
          "data.train_hours": float(scale.train_hours),
          "train.epochs": EPOCHS,
          "train.max_steps": int(scale.steps),
          "data.world_seeds": "per_run",
          "eval.closed_loop_agents": "log_replay",
          # Grain: until a4a8a3e the study preset pinned the builtin loader
          # for the first edition's rows; this edition's rows supersede
          # those, so no row needs the builtin loader and it went (issue 35).
          # A resumed run restores its data position instead of rereading
          # the epoch.
          "data.loader": "grain",
      },
      f"second edition at {scale.train_hours:g} h / {scale.steps} steps",
  )


def remake_spec(name, preset=BASE_PRESET, scale=SCALE) -> str:
  """The `experiments.sweep --config` argument that builds sweep `name` of
  the edition at `preset` and `scale` again (`get_config` reads it): the
  settings that differ from the defaults follow the name."""
  words = [name]
  if preset != BASE_PRESET:
    words.append(f"preset={preset}")
  if tuple(scale) != tuple(SCALE):
    # repr: the float reads back exactly (the hours enter the run hashes).
    words += [f"hours={float(scale.train_hours)!r}", f"steps={scale.steps}"]
  return f"configs/sweeps/second_edition.py:{','.join(words)}"


def sweeps(preset=BASE_PRESET, scale=SCALE) -> dict:
  """{sweep name: its locked sweep config} of the edition at `scale`."""
  base = base_config(preset, scale)

  def sweep(name, cells, report, seeds=SEEDS):
    return make_sweep(
        preset,
        name,
        cells,
        seeds=seeds,
        report=report,
        criteria_edition=CRITERIA_EDITION,
        base=base,
        remake=remake_spec(name, preset, scale),
    )

  return {
      "quality_grid": sweep(
          "quality_grid", quality_grid.cells(), ("range", "fov")
      ),
      "finetune_grid": sweep(
          "finetune_grid", quality_grid.cells(finetune=True), ("finetune",)
      ),
      "geometric": sweep("geometric", geometric.cells(), ("geometry",)),
      "influence": sweep("influence", influence.cells(), ("influence",)),
      "quantity_quality": sweep(
          "quantity_quality", quantity_quality.cells(base), ("quantity",)
      ),
      # Its own sizes and step budgets (each cell sets them, so `scale` does
      # not move them) and the issue's >= 3 seeds: the curves fit over sizes,
      # and its seeds are not paired against another sweep's.
      "data_scaling": sweep(
          "data_scaling", data_scaling.cells(), (), seeds=data_scaling.SEEDS
      ),
  }


def get_config(spec=None):
  """The edition's sweep that `spec` names, as `experiments.sweep --config
  configs/sweeps/second_edition.py:SPEC` builds it: a sweep's name (`sweeps`),
  then `,preset=P` and `,hours=H,steps=N` where they are not `BASE_PRESET` and
  `SCALE` (`remake_spec`, which each sweep keeps as `sweep.remake`: the SLURM
  dry run's "same as" commands), e.g. "quality_grid",
  "quality_grid,preset=cpu,hours=0.25,steps=1200".

  Raises:
    ValueError: no sweep named, or a name or setting the edition lacks.
  """
  words = (spec or "").split(",")
  name, settings = words[0], words[1:]
  given = {}
  for setting in settings:
    key, equals, value = setting.partition("=")
    if not equals or key not in ("preset", "hours", "steps") or key in given:
      raise ValueError(
          f"{setting!r} is not one of preset=P, hours=H, steps=N (each at "
          "most once)"
      )
    given[key] = value
  if ("hours" in given) != ("steps" in given):
    raise ValueError("give hours and steps together")
  scale = (
      Scale(float(given["hours"]), int(given["steps"]))
      if "hours" in given
      else SCALE
  )
  made = sweeps(given.get("preset", BASE_PRESET), scale)
  if name not in made:
    raise ValueError(
        f"name one of the edition's sweeps after the colon, not {name!r} "
        f"({', '.join(made)})"
    )
  return made[name]


def range_fov_cells() -> list[str]:
  """The grid's full-range row and 360-deg column (the cells the range, FoV
  and fine-tuning checks compare along), AV-grade first."""
  full = float("inf")
  on_axes = [
      (r, f)
      for r in quality_grid.RANGES_M
      for f in quality_grid.FOVS_DEG
      if r == full or f == 360.0
  ]
  on_axes.sort(key=lambda cell: cell != (full, 360.0))
  return [range_fov_name(r, f) for r, f in on_axes]


# The geometry finding's checks read one noisy cell, the noisiest
# (`findings.geometry_finding`), which `geometric.cells` lists last. Measured
# rates (results/second_edition/RUN.md) say the budget will not reach the end
# of the group, so that cell swaps places with the group's first cell that
# has runs to make (the parts before it borrow the grid's rows). The sittings
# ran this order from sitting 7 on; no run changes, only part numbers.
GEOMETRY_DECISIVE_CELL = "iou_0.1_rot_30"
GEOMETRY_SWAPPED_CELL = "iou_1_rot_30"


def _decisive_geometry_early(parts: list) -> list:
  """`parts` (the geometric group's) with the decisive cell's part and the
  swapped cell's part exchanged."""

  def index(cell):
    (at,) = [i for i, p in enumerate(parts) if cell in p.steps[0].cells]
    return at

  decisive, swapped = index(GEOMETRY_DECISIVE_CELL), index(
      GEOMETRY_SWAPPED_CELL
  )
  parts = list(parts)
  parts[decisive], parts[swapped] = parts[swapped], parts[decisive]
  return parts


def groups(preset=BASE_PRESET, scale=SCALE) -> list[tuple[str, list]]:
  """[(group name, its `Part`s)] in `PRIORITY` order.

  The fine-tuned twins of the range_fov cells sit in their own group, in the
  grid's workdir (quality_grid), after the groups above them: they fine-tune
  the base models range_fov trained there, so a sitting that runs them must
  use the same --workdir (or the bases train again).

  The data-scaling cells run in their own workdir (data_scaling): a run of
  exactly a grid run's config (AV-grade, 40 m / 130 deg and 20 m / 70 deg at
  1 h, seeds 0-2) borrows the row of whichever ran first
  (`workflows/study.borrow_identical_rows`); the grid's fine-tuned twin of a
  cell whose base row came from data_scaling trains that base again in
  quality_grid, and the budget prices it so.
  """
  made = sweeps(preset, scale)
  grid, tuned = made["quality_grid"], made["finetune_grid"]
  first = range_fov_cells()
  rest = [
      range_fov_name(r, f)
      for r in quality_grid.RANGES_M
      for f in quality_grid.FOVS_DEG
      if range_fov_name(r, f) not in first + list(NARROW_FOV_CELLS)
  ]

  def with_twins(names):
    """A grid cell and its fine-tuned twin in one part (they share a model)."""
    return [
        study.Part(
            "quality_grid",
            (study.Step(grid, (n,)), study.Step(tuned, (n + "_ft",))),
        )
        for n in names
    ]

  quantity = made["quantity_quality"]
  names = [c["name"] for c in quantity.sweep.cells]
  # A fine-tuned 10x cell with its base cell: they share the trained model.
  quantity_cells = [
      [n] + ([n + "_ft"] if n + "_ft" in names else [])
      for n in names
      if not n.endswith("_ft")
  ]
  paper_arm = [c for c in quantity_cells if c[0].endswith("_10x")]
  equal_steps_arm = [c for c in quantity_cells if c not in paper_arm]
  by_name = {
      "range_fov": [
          study.Part("quality_grid", (study.Step(grid, (n,)),)) for n in first
      ],
      "quantity_equal_steps": study.parts_of(
          "quantity_quality", quantity, equal_steps_arm
      ),
      "quantity_paper": study.parts_of("quantity_quality", quantity, paper_arm),
      "finetune": [
          study.Part("quality_grid", (study.Step(tuned, (n + "_ft",)),))
          for n in first
      ],
      "data_scaling": study.parts_of("data_scaling", made["data_scaling"]),
      "geometric": _decisive_geometry_early(
          study.parts_of("geometric", made["geometric"])
      ),
      "influence": study.parts_of("influence", made["influence"]),
      "narrow_fov": with_twins(NARROW_FOV_CELLS),
      "grid_rest": with_twins(rest),
  }
  return [(name, by_name[name]) for name in PRIORITY]


def parts(preset=BASE_PRESET, scale=SCALE) -> list:
  """The edition's parts in running order: the groups in `PRIORITY` order."""
  return [part for _, group in groups(preset, scale) for part in group]


# The priority groups each finding reads (`study_findings.SOURCES` names the
# published sweep; its findings page, `workflows/edition_findings.py`):
# {finding: (groups it needs, groups it reads where the budget kept them)}.
# Range and FoV compare along the full-range row and the 360-deg column and
# average over the rest of the grid where it ran; fine-tuning compares each
# twin with its base and AV-grade; quantity's paper protocol (10x data, 10x
# steps) needs its 1x AV-grade cell, which runs in the equal-steps group.
FINDING_GROUPS = {
    "range": (("range_fov",), ("narrow_fov", "grid_rest")),
    "fov": (("range_fov",), ("narrow_fov", "grid_rest")),
    "geometry": (("geometric",), ()),
    "finetune": (("range_fov", "finetune"), ("narrow_fov", "grid_rest")),
    "quantity": (("quantity_equal_steps", "quantity_paper"), ()),
    "influence": (("influence",), ()),
}
