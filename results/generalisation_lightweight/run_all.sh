#!/usr/bin/env bash
# Generalisation to rotated configurations with the learned lightweight teachers (issue 14, item 4): naive (CNN)
# vs symvd (C4-equivariant) students trained on initial scenes whose first object lies in one quadrant
# (init_sector=[0, pi/2], the CLI default), evaluated after training on that quadrant ("seen") and on its 90/180/270
# degree turns (init_rotation=1/2/3), n_final_eval_episodes=20 per split (preset cpu_lightweight).
#   block reaching: 3 seeds, its cpu_lightweight budget (1,500 env steps)
#   block pulling:  2 seeds, 2,000 env steps (its cpu_lightweight budget is 3,000: cut to fit ~45 CPU-min in all)
# One folder per task (its generalisation{.csv,_final.csv,.md,.png}); resumable (finished runs are skipped); each
# task's outputs are committed when it finishes.
#
#   nohup results/generalisation_lightweight/run_all.sh > /tmp/generalisation_lightweight.log 2>&1 &
set -u
cd "$(git rev-parse --show-toplevel)"
OUT=results/generalisation_lightweight
run_task() {  # task seeds [--set ...]
  local task=$1 seeds=$2
  shift 2
  OMP_NUM_THREADS=1 python -m sb3_symvd.experiments generalisation --preset cpu_lightweight --tasks "$task" \
    --configs naive symvd --seeds "$seeds" --workers 1 --display plain --out "$OUT/$task" "$@"
  local status=$?
  if [ "$status" -ne 0 ]; then
    echo "generalisation exited $status on $task: stopping (re-run this script to resume)"
    exit "$status"
  fi
  local files=("$OUT/$task"/generalisation.csv "$OUT/$task"/generalisation_final.csv "$OUT/$task"/generalisation.md
    "$OUT/$task"/generalisation.png)
  for attempt in 1 2 3 4 5; do
    git add "${files[@]}" && git commit -m "results/generalisation_lightweight: $task finished ($seeds seeds, naive vs symvd)" \
      -- "${files[@]}" && break
    sleep 10  # another helper's commit holds the index lock
  done
}
run_task block_reaching 3
run_task block_pulling 2 --set task_timesteps.block_pulling=2000
