#!/usr/bin/env bash
# The orbit experiment (issue 15): orbit vs symmetric vs naive distillation into the same equivariant student
# (experiment `orbit`), block reaching and block pulling, 3 seeds, WORKERS runs at a time, arm by arm, task by task:
#   world_bias/   preset cpu_lightweight_world_bias: the learned teacher + a constant world-frame drift, all arms
#   lightweight/  preset cpu_lightweight: the orbit arms only; symvd and naive_equi are the seven-task sweep's runs,
#                 imported by collect.py (identical specs), never re-run here
# The arms are orbit (every component averaged), orbit_planar (only the planar move), symvd and naive_equi.
# Resumable (finished runs are skipped); after each arm and task the CSVs, figures and tables are collected and
# committed.
#
#   WORKERS=2 setsid nohup results/orbit/run_all.sh > /tmp/orbit.log 2>&1 &      (from the repository root)
set -u
cd "$(git rev-parse --show-toplevel)"
TASKS=${TASKS:-block_reaching block_pulling}
WORKERS=${WORKERS:-1}
run() {  # preset, out, task, extra arguments: the task's 3 seeds
  OMP_NUM_THREADS=1 python -m sb3_symvd.experiments run --experiment orbit --preset "$1" --tasks "$3" \
    --seeds 3 --workers "$WORKERS" --display plain --out "results/orbit/$2" "${@:4}" || exit $?
}
collect_and_commit() {  # what finished so far: CSVs, figures and tables of both arms, and the finished runs' markers
  python results/orbit/collect.py --tasks $TASKS --seeds 3 || exit $?
  files=$(git ls-files --others --modified --exclude-standard results/orbit | grep -E '\.(csv|md|png)$')
  scripts/commit_results.sh "results/orbit: $1 finished (cumulative CSVs, run markers)" results/orbit $files
}
for task in $TASKS; do  # first the lightweight arm: its symmetric and naive runs exist, the orbit ones complete it
  run cpu_lightweight lightweight "$task" --configs orbit orbit_planar
  collect_and_commit "$task, lightweight orbit arm"
done
for task in $TASKS; do
  run cpu_lightweight_world_bias world_bias "$task"
  collect_and_commit "$task, world-bias arm"
done
