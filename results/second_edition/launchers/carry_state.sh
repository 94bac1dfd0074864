#!/bin/bash
# Carries the sitting's unpublished work across a machine replacement.
# Before sitting 10 the machine was replaced and /work/ed2 went with it
# (RUN.md). The workdir's trained models, their evaluations and the rows of
# a part not yet published are small (a model's checkpoint is ~1.6 MB); the
# generated worlds and sample records are not (GBs), and a resumed run makes
# them again from their seeds. So at a session's end, with a part in flight:
#
#   bash carry_state.sh save      # stop the sitting first (stop.sh)
#   bash carry_state.sh save quality_grid   # only these sweeps' folders
#   git add results/second_edition/carried && git commit ...
#
# and on the next machine, before the sitting starts:
#
#   bash carry_state.sh restore   # only where /work/ed2/work is missing
#
# Naming sweep folders keeps the archive small: the runs of published parts
# are not needed again (their rows are in results/), only the part in flight.
# Once the part is published the archive is removed (git rm).
set -euo pipefail
work="${ED2_WORK:-/work/ed2/work}"
here="$(cd "$(dirname "$0")/.." && pwd)"
archive="$here/carried/work.tar.gz"
case "${1:-}" in
  save)
    mkdir -p "$(dirname "$archive")"
    shift
    for sweep in "$@"; do
      [ -d "$work/$sweep" ] || { echo "no $work/$sweep" >&2; exit 1; }
    done
    tar -C "$work" -czf "$archive.tmp" "${@:-.}"   # no sweeps named: all
    mv "$archive.tmp" "$archive"
    echo "saved $work into $archive ($(du -h "$archive" | cut -f1))"
    tar -tzf "$archive" | grep -c "checkpoints/.*/_CHECKPOINT_METADATA$" |
      xargs echo "checkpoints carried:" || true
    ;;
  restore)
    if [ -d "$work" ] && [ -n "$(ls -A "$work")" ]; then
      echo "$work exists: nothing restored"; exit 0
    fi
    [ -f "$archive" ] || { echo "no $archive"; exit 1; }
    mkdir -p "$work"
    tar -C "$work" -xzf "$archive"
    echo "restored $archive into $work"
    ;;
  *)
    echo "usage: $0 save [sweep ...] | restore" >&2; exit 2
    ;;
esac
