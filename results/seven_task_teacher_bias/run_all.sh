#!/usr/bin/env bash
# The controlled teacher-bias comparison (issue 14, item 3): naive, naive_equi and symvd students on block reaching
# (1,500 env steps, 3 seeds) distilling the calibrated planner with a world-frame planar bias (preset cpu_world_bias)
# and with an orientation-dependent one (cpu_orientation_bias), then both arms side by side in one figure and table.
# Resumable: finished runs are skipped (also from a fresh clone: their spec.json / done.json are committed); each
# finished arm's CSV, figures and run markers are committed.
#
#   setsid nohup results/seven_task_teacher_bias/run_all.sh > /tmp/teacher_bias.log 2>&1 &   (from the repository root)
set -u
cd "$(git rev-parse --show-toplevel)"
OUT=results/seven_task_teacher_bias
SEEDS=${SEEDS:-3}
WORKERS=${WORKERS:-1}

for arm in world orientation; do
  OMP_NUM_THREADS=1 python -m sb3_symvd.experiments run --experiment teacher_bias --preset "cpu_${arm}_bias" \
    --tasks block_reaching --seeds "$SEEDS" --workers "$WORKERS" --display plain --out "$OUT/$arm"
  status=$?
  if [ "$status" -ne 0 ]; then
    echo "teacher_bias exited $status on the $arm arm: stopping (re-run this script to resume)"
    exit "$status"
  fi
  prefix="$OUT/$arm/teacher_bias"
  scripts/commit_results.sh "results/seven_task_teacher_bias: the $arm-bias arm finished ($SEEDS seeds x 3 configurations, run markers)" "$OUT" \
    "$prefix.csv" "$prefix.md" "$prefix"_per_seed.md "$prefix.png" "$prefix"_aggregate.png
done

python -m sb3_symvd.experiments plot --results "$OUT/world/teacher_bias.csv" "$OUT/orientation/teacher_bias.csv" \
  --labels "world bias" "orientation bias" --out "$OUT/teacher_bias" || exit $?
scripts/commit_results.sh "results/seven_task_teacher_bias: world vs orientation bias side by side" "$OUT" "$OUT"/teacher_bias.md \
  "$OUT"/teacher_bias_per_seed.md "$OUT"/teacher_bias.png "$OUT"/teacher_bias_aggregate.png
