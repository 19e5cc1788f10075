#!/usr/bin/env bash
# The seven-task experiment (issue 14): 4 configurations x 7 tasks x 3 seeds with the learned lightweight teachers,
# task by task, WORKERS runs at a time (default 1). Resumable: finished runs are skipped, so re-running
# this script continues where it stopped. Each task starts once its teacher checkpoint is committed; when a task
# finishes, the cumulative CSV, figures, tables and the finished runs' markers (spec.json, progress.csv, done.json:
# what lets a fresh clone resume) are committed. WORKERS=2 runs two at a time (one per core, one thread each).
#
#   setsid nohup results/seven_task/run_all.sh > /tmp/seven_task.log 2>&1 &      (from the repository root)
set -u
cd "$(git rev-parse --show-toplevel)"
TASKS=(block_reaching block_pulling block_pushing object_picking drawer_opening block_in_bowl block_stacking)
SEEDS=${SEEDS:-3}
WORKERS=${WORKERS:-1}
OUT=results/seven_task
finished=()
for task in "${TASKS[@]}"; do
  until git ls-files --error-unmatch "results/teachers/$task/td3bc.zip" > /dev/null 2>&1; do
    echo "$(date -u +%H:%M) waiting for the committed teacher results/teachers/$task/td3bc.zip"
    sleep 120
  done
  finished+=("$task")
  done_runs=$(ls "$OUT"/runs/*/*/"$task"/seed_*/done.json 2> /dev/null | wc -l)
  if [ "$task" != "${TASKS[-1]}" ] && [ "$done_runs" -ge $((4 * SEEDS)) ]; then
    # Finished in an earlier sitting: the next task's sweep rewrites the cumulative outputs with it, so running
    # the sweep for this task alone would only commit a CSV that lacks the later tasks.
    continue
  fi
  OMP_NUM_THREADS=1 nice -n 10 python -m sb3_symvd.experiments run --experiment distillation \
    --preset cpu_lightweight --tasks "${finished[@]}" --seeds "$SEEDS" --workers "$WORKERS" --display plain \
    --out "$OUT"
  status=$?
  if [ "$status" -ne 0 ]; then
    echo "sweep exited $status on $task: stopping (re-run this script to resume)"
    exit "$status"
  fi
  scripts/commit_results.sh "results/seven_task: $task finished ($SEEDS seeds x 4 configurations, cumulative CSV, run markers)" \
    "$OUT" "$OUT/distillation.csv" "$OUT/distillation.md" "$OUT/distillation_per_seed.md" "$OUT/distillation.png" \
    "$OUT/distillation_aggregate.png"
done
