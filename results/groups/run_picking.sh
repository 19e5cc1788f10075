#!/usr/bin/env bash
# D4 vs C4 SymVD students on a second task (issue 15): object picking, preset cpu_lightweight (the task's learned
# TD3+BC teacher, 100 demonstration episodes, 3,000 env steps), 3 seeds. The C4 student's runs are the seven-task
# sweep's symvd runs (identical settings, results/seven_task), so only the D4 students run here: first at n_hidden=32
# (C4's number of fields, ~3x its CPU time), then at n_hidden=16 (C4's width and FLOPs). Resumable; after each
# student the merged CSV, figure and table (results/groups/d4_vs_c4.*) are written and committed.
#
#   WORKERS=2 setsid nohup results/groups/run_picking.sh > /tmp/groups.log 2>&1 &      (from the repository root)
set -u
cd "$(git rev-parse --show-toplevel)"
WORKERS=${WORKERS:-1}
for n_hidden in 32 16; do
  out=results/groups/object_picking/d4_$n_hidden
  OMP_NUM_THREADS=1 python -m sb3_symvd.experiments run --experiment distillation --configs symvd \
    --preset cpu_lightweight --tasks object_picking --seeds 3 --workers "$WORKERS" --display plain \
    --set equi_policy_kwargs.group=D4 equi_policy_kwargs.n_hidden=$n_hidden --out "$out" || exit $?
  python results/groups/d4_vs_c4.py || exit $?
  scripts/commit_results.sh "results/groups: D4-$n_hidden SymVD student on object picking, 3 seeds" "$out" \
    "$out"/distillation.* results/groups/d4_vs_c4.csv results/groups/d4_vs_c4.md results/groups/d4_vs_c4.png
done
