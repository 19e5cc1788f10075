#!/usr/bin/env bash
# The reference-budget comparison (preset `reference`: 5 envs, one update per vector step, 10,000 updates, an
# evaluation over 20 episodes every 500 updates, a final one over 100, 100 demonstration episodes of each task's
# learned teacher, the CPU preset's 64x64 networks, a checkpoint every 2,000 updates).
#   phase0/  block pulling, 3 seeds, 3,000 updates: SymVD against the control (equi_sac: the same equivariant
#            student and demonstrations, no distillation) and two labelled variants of its demonstration protocol
#            (symvd_success_demos: only the successful demo episodes stored; symvd_demo_bc: every action dim
#            distilled on the demo rows)
#   phase1/  block pulling and object picking, 3 seeds, 10,000 updates: naive, naive_equi, symvd, orbit_planar,
#            equi_sac (experiment `reference`, the paper's protocol as written); seeds 3-4 for every configuration
#            whose final reward after 3 seeds lies within 0.35 of another's (collect.py --more-seeds, decided per
#            task before any of those runs); then, in the same folder, the two
#            phase-0 variants that changed the outcome (experiment `reference_variants`: symvd_success_demos,
#            symvd_demo_bc) as extra, labelled configurations
#   phase2   adaptive against constant lambda (experiment `adaptive`: naive with the PD weight, naive_constant with
#            lambda = 1) on block pulling, 3 seeds, 10,000 updates: its runs live in phase1/ (the naive runs are
#            phase 1's), the collected tables and figures in phase2/
# Resumable: finished runs are skipped, an unfinished run resumes from its last checkpoint (within a machine: the
# checkpoints are not committed). A background loop commits every finished run's markers every 5 minutes; each
# phase's CSV, figures and tables are committed when its sweep ends.
#
#   WORKERS=2 setsid nohup results/reference_budget/run_all.sh > /tmp/reference.log 2>&1 &   (from the repo root)
set -u
cd "$(git rev-parse --show-toplevel)"
WORKERS=${WORKERS:-2}
OUT=results/reference_budget
PHASES=${PHASES:-phase0 phase1 phase2}
commit_finished() {  # the markers of every finished run not yet committed, plus the given outputs
  scripts/commit_results.sh "$1" "$OUT" "${@:2}"
}
( while sleep 300; do commit_finished "results/reference_budget: finished runs (markers)"; done ) &
committer=$!
trap 'kill $committer 2>/dev/null' EXIT
sweep() {  # phase, experiment, tasks..., then -- and extra arguments
  local phase=$1 experiment=$2
  shift 2
  OMP_NUM_THREADS=1 python -m sb3_symvd.experiments run --experiment "$experiment" --preset reference \
    --seeds 3 --workers "$WORKERS" --display plain --heartbeat 600 --out "$OUT/$phase" "$@"
  local status=$?
  outputs=$(git ls-files --others --modified --exclude-standard "$OUT/$phase" | grep -E '\.(csv|md|png)$')
  commit_finished "results/reference_budget: $phase sweep ended (status $status; cumulative CSV, figures, markers)" $outputs
  return $status
}
collected() {  # a phase's tables and figures over all its seeds (a sweep of some seeds writes only theirs)
  python results/reference_budget/collect.py --phases "$1"
  [ "$1" = phase1 ] && python -m sb3_symvd.experiments plot --results "$OUT/phase1/reference.csv"
  commit_finished "results/reference_budget: $1 tables and figures (all seeds)" \
    $(git ls-files --others --modified --exclude-standard "$OUT/$1" | grep -E '\.(csv|md|png)$')
}
for phase in $PHASES; do
  case $phase in
    phase0) sweep phase0 reference_phase0 --tasks block_pulling --set total_timesteps=15000 || exit $? ;;
    phase1)
      sweep phase1 reference --tasks block_pulling object_picking || exit $?
      # the protocol, fixed before the runs: configurations ending within 0.35 of another after 3 seeds get seeds 3-4
      mapfile -t closer < <(python results/reference_budget/collect.py --more-seeds)
      for line in "${closer[@]}"; do
        read -r task configs <<< "$line"
        sweep phase1 reference --tasks "$task" --configs $configs --seeds 2 --first-seed 3 || exit $?
      done
      sweep phase1 reference_variants --tasks block_pulling object_picking || exit $?
      collected phase1 ;;
    phase2)
      sweep phase1 adaptive --tasks block_pulling || exit $?
      collected phase2 ;;
  esac
done
