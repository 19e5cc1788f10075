"""The reference-budget collector's protocol decisions (results/reference_budget/collect.py), on made-up per-run
rows: which configurations get seeds 3-4, and the teacher row counting seeds rather than runs."""

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "results" / "reference_budget" / "collect.py"


@pytest.fixture(scope="module")
def reference_collect():
    spec = importlib.util.spec_from_file_location("reference_collect", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _runs(finals: dict[str, list[float]], task: str = "block_pulling") -> pd.DataFrame:
    rows = [
        {"task": task, "config": config, "seed": seed, "final": value, "teacher": 0.4 + 0.01 * seed}
        for config, values in finals.items()
        for seed, value in enumerate(values)
    ]
    return pd.DataFrame(rows)


def test_configurations_within_the_margin_get_more_seeds(reference_collect):
    runs = _runs({"naive": [0.1, 0.2, 0.3], "symvd": [0.3, 0.4, 0.5], "orbit_planar": [0.9, 1.0, 0.95]})
    needing = reference_collect.configs_needing_seeds(runs, ["naive", "symvd", "orbit_planar"], 0.35, 3)
    assert needing == {"block_pulling": ["naive", "symvd"]}  # 0.2 apart; orbit_planar >= 0.55 from both


def test_nothing_is_decided_before_every_configuration_has_its_seeds(reference_collect):
    runs = _runs({"naive": [0.1, 0.2, 0.3], "symvd": [0.3, 0.4]})
    assert reference_collect.configs_needing_seeds(runs, ["naive", "symvd"], 0.35, 3) == {}
    runs = _runs({"naive": [0.1, 0.2, 0.3]})
    assert reference_collect.configs_needing_seeds(runs, ["naive", "symvd"], 0.35, 3) == {}


def test_configurations_far_apart_need_no_more_seeds(reference_collect):
    runs = _runs({"naive": [0.0, 0.0, 0.0], "symvd": [0.9, 0.9, 0.9]})
    assert reference_collect.configs_needing_seeds(runs, ["naive", "symvd"], 0.35, 3) == {}


def test_the_teacher_row_counts_seeds_not_runs(reference_collect):
    runs = _runs({"naive": [0.1, 0.2, 0.3], "symvd": [0.3, 0.4, 0.5]})
    for column in ("final_100", "mean_over_evals", "updates_to_teacher", "updates_to_target", "cpu_s"):
        runs[column] = 1.0
    table = reference_collect.summary_table(runs)
    teacher_row = next(line for line in table.splitlines() if "teacher (its demonstrations)" in line)
    assert "(n=3)" in teacher_row and "(n=6)" not in teacher_row


def test_comparisons_need_three_runs_a_side_and_use_each_seeds_teacher(reference_collect):
    runs = _runs({"naive": [0.1, 0.2, 0.3], "symvd": [0.5, 0.6, 0.7], "naive_equi": [0.9]})
    table = reference_collect.comparisons_table(runs)
    rows = {line.split(" | ")[0].lstrip("| "): line for line in table.splitlines()[2:]}
    assert "| 3 / 3 | 1.00 [1.00, 1.00] | +0.40 |" in rows["symvd > naive"]
    # the teacher side is one value per seed (0.40, 0.41, 0.42), not one per run of every configuration
    assert "| 3 / 3 | 1.00 [1.00, 1.00] | +0.19 |" in rows["symvd > teacher"]
    assert "fewer than 3 runs a side" in rows["symvd > naive_equi"] and "-0.30" in rows["symvd > naive_equi"]
    assert "orbit_planar > symvd" not in rows  # no orbit runs: no row
