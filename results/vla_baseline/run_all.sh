#!/usr/bin/env bash
# The paper's baseline experiment (Fig. results2) with a VLA-style teacher: experiment `vla_baseline` (sac, naive,
# symvd, naive_equi) on block pulling and drawer opening, 3 seeds, preset $PRESET (default reference_vla: the
# reference budget of results/reference_budget, 10,000 updates from 5 envs; cpu_vla: the seven-task budgets), its
# runs, CSV, figures and tables in results/vla_baseline/$PRESET/. Each task's TinyVLA
# (results/vla_baseline/teacher/<task>/tiny_vla.pt, from `train-vla`, see README.md here) is served over /act on
# localhost in its own process, on its port of configs.VLA_TEACHER_PORTS, and every student queries it through
# VLATeacher over HTTP. Resumable (finished runs are skipped); after each task the CSV, figures and tables and the
# finished runs' markers are committed. Extra arguments go to every `run` (e.g. --set total_timesteps=1500).
#
#   WORKERS=1 setsid nohup results/vla_baseline/run_all.sh > /tmp/vla_baseline.log 2>&1 &      (from the repository root)
set -u
cd "$(git rev-parse --show-toplevel)"
TASKS=${TASKS:-block_pulling drawer_opening}
WORKERS=${WORKERS:-1}
SEEDS=${SEEDS:-3}
PRESET=${PRESET:-reference_vla}
OUT=results/vla_baseline/$PRESET
servers=()
stop_servers() { for pid in "${servers[@]}"; do kill "$pid" 2>/dev/null; wait "$pid" 2>/dev/null; done; }
trap stop_servers EXIT
for task in $TASKS; do  # one server per task, each in its own process
  read -r port checkpoint < <(python -c "from sb3_symvd.experiments.configs import VLA_TEACHER_PORTS as P, \
VLA_TEACHERS_DIR as D; print(P['$task'], f'{D}/$task/tiny_vla.pt')") || exit 2
  [ -f "$checkpoint" ] || { echo "no TinyVLA teacher at $checkpoint: train it (results/vla_baseline/README.md)" >&2; exit 2; }
  OMP_NUM_THREADS=1 python -m sb3_symvd.teachers serve --tiny-vla "$checkpoint" --port "$port" \
    > "${TMPDIR:-/tmp}/vla_serve_$task.log" 2>&1 &
  servers+=($!)
  python -c "
import socket, sys, time
for _ in range(120):  # the server imports torch first
    try:
        socket.create_connection(('127.0.0.1', $port), timeout=1).close(); sys.exit(0)
    except OSError:
        time.sleep(0.5)
sys.exit('the TinyVLA server of $task did not open port $port')" || exit 2
done
run() {  # tasks, then the extra arguments
  OMP_NUM_THREADS=1 python -m sb3_symvd.experiments run --experiment vla_baseline --preset "$PRESET" --tasks $1 \
    --seeds "$SEEDS" --workers "$WORKERS" --display plain --out "$OUT" "${@:2}" || exit $?
}
commit() {  # the CSV, figures and tables written so far, and the finished runs' markers
  files=$(git ls-files --others --modified --exclude-standard "$OUT" | grep -E '\.(csv|md|png)$')
  scripts/commit_results.sh "results/vla_baseline: $1 (CSV, figures, tables, run markers)" "$OUT" $files
}
for task in $TASKS; do
  run "$task" "$@"
  commit "$task finished"
done
run "$TASKS" "$@"  # every run is done: the CSV, figures and tables of both tasks together
commit "every task finished"
