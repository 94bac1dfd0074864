#!/bin/bash
# Second edition from sitting 7 on: as run4.sh (frozen /work/ed2_src, tfds'
# shuffle buffer raised), and the geometric group's decisive cell first.
# The geometry finding needs one noisy cell only, the noisiest (IoU 0.1 with
# 30 deg rotation noise, `findings.geometry_finding`); at 51eaad3 it is the
# group's last part, and measured rates say the budget will not reach the end
# of the group. Moving it first changes no run (a run's identity is its
# config); only the part numbers of the geometric group in parts.csv.
cd /work/ed2_src
echo "=== $(date -u +%FT%TZ) start $(git rev-parse --short HEAD) (shuffle buffer 12 GiB, geometric iou_0.1_rot_30 first)"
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
sys.argv = ['experiments.study'] + sys.argv[1:]
runpy.run_module('experiments.study', run_name='__main__', alter_sys=True)
" --plan second_edition --workdir /work/ed2/work \
  --results /work/ed2/results --budget_hours 20.4 --hours "${HOURS:-2.8}" "$@"
rc=$?; echo "=== $(date -u +%FT%TZ) done rc=$rc"
