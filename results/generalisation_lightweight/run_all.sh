#!/usr/bin/env bash
# Generalisation to rotated configurations with the learned lightweight teachers (issue 14, item 4): naive (CNN)
# vs symvd (C4-equivariant) students on block reaching and block pulling, trained on initial scenes whose first
# object lies in one quadrant (init_sector=[0, pi/2], the CLI default) and evaluated after training on that quadrant
# ("seen") and on its 90/180/270 degree turns (init_rotation=1/2/3), 20 episodes per split (preset cpu_lightweight).
# Budgets: 1,500 env steps on both tasks (block reaching's cpu_lightweight budget; block pulling's is 3,000, cut to
# 1,500 to fit the shared machine).
#
# Seed by seed: round n runs seeds 0..n-1 of both tasks (finished runs are skipped, so re-running resumes) and
# commits the cumulative generalisation{.csv,_final.csv,.md,.png} and the finished runs' markers.
#
#   nohup results/generalisation_lightweight/run_all.sh > /tmp/generalisation_lightweight.log 2>&1 &
set -u
cd "$(git rev-parse --show-toplevel)"
OUT=results/generalisation_lightweight
SEEDS=${SEEDS:-3}
FILES=("$OUT"/generalisation.csv "$OUT"/generalisation_final.csv "$OUT"/generalisation.md "$OUT"/generalisation.png)
for n in $(seq 1 "$SEEDS"); do
  OMP_NUM_THREADS=1 python -m sb3_symvd.experiments generalisation --preset cpu_lightweight \
    --tasks block_reaching block_pulling --configs naive symvd --seeds "$n" \
    --set task_timesteps.block_pulling=1500 --workers "${WORKERS:-1}" --display plain --out "$OUT"
  status=$?
  if [ "$status" -ne 0 ]; then
    echo "generalisation exited $status at seed round $n: stopping (re-run this script to resume)"
    exit "$status"
  fi
  scripts/commit_results.sh "results/generalisation_lightweight: seeds 0-$((n - 1)) of block reaching and pulling finished (run markers)" \
    "$OUT" "${FILES[@]}"
done
