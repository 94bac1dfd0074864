#!/bin/bash
# Second edition from sitting 11 on: as sitting8_on.sh (frozen /work/ed2_src,
# tfds' shuffle buffer raised, the geometric group's decisive cell first,
# fine-tuning that starts on the mesh), and three parts moved ahead of the
# rest of the fine-tuned twins.
# Before sitting 10 the machine was replaced and /work/ed2 went with it: the
# 50 trained models of parts 0-9, part 10's four finished base runs and every
# generated world and sample record. The rows were published and stay. A
# fine-tuned twin of a range_fov cell (parts 13-19) now retrains its base model
# first (the same config, so the same run), which makes a twin cell cost about
# as much as a geometric cell (~1.1 h instead of the plan's ~0.1 h), and the
# budget left holds only a few of either. So that both findings that still
# wait get their deciding cells, three parts go first after the quantity
# group, chosen by the plan's own rules, not by any result:
#   - the twin of 20 m / 360 deg, the shortest range of the grid's 360 deg row;
#   - geometric IoU 0.1 with 30 deg, the one noisy cell the geometry checks
#     read, after the group's two reference parts (AV-grade and 20 m / 360 deg,
#     whose rows are copied from quality_grid in seconds), so that the sweep
#     has its references whenever the edition stops;
#   - the twin of full range / 70 deg, the narrowest FoV of the full-range row.
# The rest keep the plan's order. No run changes (a run's identity is its
# config); only part numbers in parts.csv do.
cd /work/ed2_src
echo "=== $(date -u +%FT%TZ) start $(git rev-parse --short HEAD) (shuffle buffer 12 GiB, geometric iou_0.1_rot_30 first, fine-tuning onto the mesh, 3 parts promoted)"
python -c "
import runpy, sys
from tensorflow_datasets.core import shuffle
shuffle.MAX_MEM_BUFFER_SIZE = 12 << 30
from configs.sweeps import second_edition
frozen_groups = second_edition.groups
DECISIVE = 'iou_0.1_rot_30'
SWAP = 'iou_1_rot_30'  # the group's first part with runs to make
def groups(*args, **kwargs):
  made = []
  for name, parts in frozen_groups(*args, **kwargs):
    if name == 'geometric':
      labels = [p.label for p in parts]
      at = [i for i, p in enumerate(parts) if any(DECISIVE in s.cells for s in p.steps)]
      swap = [i for i, p in enumerate(parts) if any(SWAP in s.cells for s in p.steps)]
      assert len(at) == 1 and len(swap) == 1 and swap[0] < at[0], labels
      parts = list(parts)
      parts[at[0]], parts[swap[0]] = parts[swap[0]], parts[at[0]]
    made.append((name, parts))
  return made
second_edition.groups = groups
import jax
from avplan_jax.train import sharding, starting_state
frozen_initial_state = starting_state.initial_state
def initial_state(plan, seed, raster_hwc, variables=None):
  if variables is not None:
    variables = jax.device_put(variables, sharding.replicated_sharding(plan.mesh))
  return frozen_initial_state(plan, seed, raster_hwc, variables)
starting_state.initial_state = initial_state
from avplan_jax.workflows import study_budget
frozen_kept_parts = study_budget.kept_parts
PROMOTED = [('quality_grid', 'range_20m_fov_360_ft'), ('geometric', 'iou_1_rot_0'),
            ('geometric', 'range_20m_fov_360'), ('geometric', 'iou_0.1_rot_30'),
            ('quality_grid', 'range_full_fov_70_ft')]
def kept_parts(groups, choices):
  parts = frozen_kept_parts(groups, choices)
  def holds(part, name, cell):
    return part.name == name and any(cell in s.cells for s in part.steps)
  promoted = []
  for name, cell in PROMOTED:
    found = [p for p in parts if holds(p, name, cell)]
    assert len(found) == 1, (name, cell, [p.label for p in found])
    promoted.append(found[0])
  rest = [p for p in parts if not any(p is q for q in promoted)]
  first_twin = next(i for i, p in enumerate(rest) if p.label.startswith('finetune_grid:'))
  return rest[:first_twin] + promoted + rest[first_twin:]
study_budget.kept_parts = kept_parts
sys.argv = ['experiments.study'] + sys.argv[1:]
runpy.run_module('experiments.study', run_name='__main__', alter_sys=True)
" --plan second_edition --workdir /work/ed2/work \
  --results /work/ed2/results --budget_hours 20.4 --hours "${HOURS:-2.8}" "$@"
rc=$?; echo "=== $(date -u +%FT%TZ) done rc=$rc"
