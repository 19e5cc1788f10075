"""Merge the C4 and D4 SymVD sweeps on block reaching into one CSV, figure and table (results/groups/d4_vs_c4.*).

The sweeps (CPU preset, 300 env steps, 25 demonstrations; the D4 student at n_hidden=16, the width and FLOPs of the
C4 student's 32 fields, and at n_hidden=32, C4's number of fields: twice its channels, about 3x its CPU time; why
the narrow one fails: results/groups/diagnose_d4.py)::

    python -m sb3_symvd.experiments run --experiment distillation --configs symvd --tasks block_reaching \\
        --seeds 5 --workers 1 --out results/groups/c4
    python -m sb3_symvd.experiments run --experiment distillation --configs symvd --tasks block_reaching \\
        --seeds 5 --workers 1 --set equi_policy_kwargs.group=D4 equi_policy_kwargs.n_hidden=16 --out results/groups/d4
    python -m sb3_symvd.experiments run --experiment distillation --configs symvd --tasks block_reaching \\
        --seeds 5 --workers 1 --set equi_policy_kwargs.group=D4 equi_policy_kwargs.n_hidden=32 \\
        --out results/groups/d4_32
    python results/groups/d4_vs_c4.py
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from sb3_symvd.experiments.plotting import load_results, plot_curves, results_table

HERE = Path(__file__).resolve().parent
STUDENTS = {
    "c4": "SymVD, C4 student (32 fields)",
    "d4": "SymVD, D4 student (16 fields)",
    "d4_32": "SymVD, D4 student (32 fields)",
}


def main() -> None:
    parts = []
    for folder, name in STUDENTS.items():
        frame = load_results(HERE / folder / "distillation.csv")
        parts.append(frame.assign(config=name))
    merged = pd.concat(parts, ignore_index=True)
    merged.to_csv(HERE / "d4_vs_c4.csv", index=False)
    plot_curves(merged, HERE / "d4_vs_c4.png", title="block reaching: D4 vs C4 SymVD students")
    table = results_table(merged)
    (HERE / "d4_vs_c4.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
