#!/usr/bin/env bash
# Commit a sweep's outputs together with the markers (spec.json, progress.csv, done.json) of every finished run
# under OUT_DIR that git does not track yet: what lets a fresh clone resume the sweep. Retries while another commit
# holds the index lock.
#
#   scripts/commit_results.sh MESSAGE OUT_DIR [FILE ...]
set -u
message=$1
out_dir=$2
shift 2
outputs=("$@")
for done in $(git ls-files --others --exclude-standard "$out_dir" | grep '/done\.json$'); do
  run=$(dirname "$done")
  outputs+=("$run/spec.json" "$run/progress.csv" "$run/done.json")
done
[ "${#outputs[@]}" -gt 0 ] || exit 0  # nothing finished and no outputs: nothing to commit
for attempt in 1 2 3 4 5; do
  git add "${outputs[@]}" || { sleep 10; continue; }
  git diff --cached --quiet -- "${outputs[@]}" && exit 0  # unchanged since the last commit
  git commit -q -m "$message" -- "${outputs[@]}" && exit 0
  sleep 10
done
echo "could not commit ${outputs[*]}" >&2
exit 1
