#!/bin/bash
# Second edition from sitting 8 on: as run5.sh (frozen /work/ed2_src, tfds'
# shuffle buffer raised, the geometric group's decisive cell first), and
# fine-tuning that starts on a 2-device mesh. At 51eaad3 a fine-tuning phase
# restores its base model's weights onto one device and then asks jit for a
# state replicated over the mesh's two: "Received incompatible devices for
# jitted computation" (sitting 7, 07:39 UTC, the first fine-tuned 10x cell).
# The wrapper copies the restored weights onto the mesh first, as main's fix
# does; the values are the same, only where they live changes.
# The geometry finding needs one noisy cell only, the noisiest (IoU 0.1 with
# 30 deg rotation noise, `findings.geometry_finding`); at 51eaad3 it is the
# group's last part, and measured rates say the budget will not reach the end
# of the group. Moving it first changes no run (a run's identity is its
# config); only the part numbers of the geometric group in parts.csv.
cd /work/ed2_src
echo "=== $(date -u +%FT%TZ) start $(git rev-parse --short HEAD) (shuffle buffer 12 GiB, geometric iou_0.1_rot_30 first, fine-tuning onto the mesh)"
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
sys.argv = ['experiments.study'] + sys.argv[1:]
runpy.run_module('experiments.study', run_name='__main__', alter_sys=True)
" --plan second_edition --workdir /work/ed2/work \
  --results /work/ed2/results --budget_hours 20.4 --hours "${HOURS:-2.8}" "$@"
rc=$?; echo "=== $(date -u +%FT%TZ) done rc=$rc"
