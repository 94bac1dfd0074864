#!/bin/bash
# Second edition, sitting 4 onwards: as run3.sh, from the frozen checkout
# /work/ed2_src, but TFDS's in-memory shuffle buffer is raised before the
# study starts. At 51eaad3 a split larger than TFDS's 1 GB buffer (the 10 h
# cells of quantity_equal_steps) spills to disk buckets through tf.io.gfile,
# and TensorFlow is not installed: sitting 4 stopped there (04:46 UTC). The
# in-memory and on-disk paths write the same order (both sort by the keys'
# hashes), so the records are those a TensorFlow install would write.
cd /work/ed2_src
echo "=== $(date -u +%FT%TZ) start $(git rev-parse --short HEAD) (shuffle buffer 12 GiB)"
python -c "
import runpy, sys
from tensorflow_datasets.core import shuffle
shuffle.MAX_MEM_BUFFER_SIZE = 12 << 30
sys.argv = ['experiments.study'] + sys.argv[1:]
runpy.run_module('experiments.study', run_name='__main__', alter_sys=True)
" --plan second_edition --workdir /work/ed2/work \
  --results /work/ed2/results --budget_hours 20.4 --hours 2.8
rc=$?; echo "=== $(date -u +%FT%TZ) done rc=$rc"
