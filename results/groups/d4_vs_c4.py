"""Merge the C4 and D4 SymVD sweeps into one CSV, figure and table (results/groups/d4_vs_c4.*), on two tasks.

The D4 student runs at n_hidden=16, the width and FLOPs of the C4 student's 32 fields, and at n_hidden=32, C4's number
of fields: twice its channels, about 3x its CPU time (why the narrow one fails: results/groups/diagnose_d4.py).

Block reaching, CPU preset (300 env steps, 25 demonstrations, the calibrated planner), 5 seeds::

    python -m sb3_symvd.experiments run --experiment distillation --configs symvd --tasks block_reaching \\
        --seeds 5 --workers 1 --out results/groups/c4
    python -m sb3_symvd.experiments run --experiment distillation --configs symvd --tasks block_reaching \\
        --seeds 5 --workers 1 --set equi_policy_kwargs.group=D4 equi_policy_kwargs.n_hidden=16 --out results/groups/d4
    python -m sb3_symvd.experiments run --experiment distillation --configs symvd --tasks block_reaching \\
        --seeds 5 --workers 1 --set equi_policy_kwargs.group=D4 equi_policy_kwargs.n_hidden=32 \\
        --out results/groups/d4_32

Object picking, preset cpu_lightweight (3,000 env steps, 100 demonstrations, the learned TD3+BC teacher), 3 seeds:
the C4 runs are the seven-task sweep's symvd runs, the D4 ones ``results/groups/run_picking.sh``. Then::

    python results/groups/d4_vs_c4.py
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from sb3_symvd.experiments.plotting import load_results, plot_curves, results_table

HERE = Path(__file__).resolve().parent
C4, D4_16, D4_32 = "SymVD, C4 student (32 fields)", "SymVD, D4 student (16 fields)", "SymVD, D4 student (32 fields)"
#: (tidy CSV of a sweep, its task, the student's name); the seven-task CSV holds every configuration and task
SWEEPS = [
    (HERE / "c4" / "distillation.csv", "block_reaching", C4),
    (HERE / "d4" / "distillation.csv", "block_reaching", D4_16),
    (HERE / "d4_32" / "distillation.csv", "block_reaching", D4_32),
    (HERE.parent / "seven_task" / "distillation.csv", "object_picking", C4),
    (HERE / "object_picking" / "d4_32" / "distillation.csv", "object_picking", D4_32),
    (HERE / "object_picking" / "d4_16" / "distillation.csv", "object_picking", D4_16),
]


def main() -> None:
    parts = []
    for path, task, name in SWEEPS:
        if not path.exists():
            print(f"skipped {path}: not run yet")
            continue
        frame = load_results(path)
        parts.append(frame[(frame.task == task) & (frame.config == "symvd")].assign(config=name))
    merged = pd.concat(parts, ignore_index=True)
    merged.to_csv(HERE / "d4_vs_c4.csv", index=False)
    plot_curves(merged, HERE / "d4_vs_c4.png", title="D4 vs C4 SymVD students")
    table = results_table(merged)
    (HERE / "d4_vs_c4.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
