#!/usr/bin/env bash
# D4 vs C4 SymVD students on a second task (issue 15): object picking, preset cpu_lightweight (the task's learned
# TD3+BC teacher, 100 demonstration episodes, 3,000 env steps), 3 seeds. The C4 student's runs are the seven-task
# sweep's symvd runs (identical settings, results/seven_task), so only the D4 students run here: at n_hidden=32
# (C4's number of fields, ~3x its CPU time) on two workers and, beside it, at n_hidden=16 (C4's width and FLOPs) on
# one, which fills the core the third 32-field run leaves idle. Resumable; each student commits its finished runs,
# then the merged CSV, figure and table (results/groups/d4_vs_c4.*) are written and committed.
#
#   setsid nohup results/groups/run_picking.sh > /tmp/groups.log 2>&1 &      (from the repository root)
set -u
cd "$(git rev-parse --show-toplevel)"
student() {  # n_hidden, workers
  local out=results/groups/object_picking/d4_$1
  OMP_NUM_THREADS=1 python -m sb3_symvd.experiments run --experiment distillation --configs symvd \
    --preset cpu_lightweight --tasks object_picking --seeds 3 --workers "$2" --display plain \
    --set equi_policy_kwargs.group=D4 equi_policy_kwargs.n_hidden="$1" --out "$out" || return $?
  scripts/commit_results.sh "results/groups: D4-$1 SymVD student on object picking, 3 seeds" "$out" "$out"/distillation.*
}
student 32 2 > /tmp/groups_d4_32.log 2>&1 &
student 16 1 > /tmp/groups_d4_16.log 2>&1 &
wait
python results/groups/d4_vs_c4.py || exit $?
scripts/commit_results.sh "results/groups: D4 vs C4 on block reaching and object picking (merged CSV, table, figure)" \
  results/groups results/groups/d4_vs_c4.csv results/groups/d4_vs_c4.md results/groups/d4_vs_c4.png
