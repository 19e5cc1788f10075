"""The reference-budget collector (results/reference_budget/collect.py): its protocol decisions on made-up per-run
rows (which configurations get seeds 3-4, the teacher row counting seeds rather than runs, the decision rule), and
the committed phase-1 results against the docs that report them."""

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


def _two_tasks(finals: dict[str, list[float]], other: dict[str, list[float]] | None = None) -> pd.DataFrame:
    return pd.concat([_runs(finals), _runs(other or finals, task="object_picking")], ignore_index=True)


CORE_LOW = {"naive": [0.1, 0.2, 0.3], "naive_equi": [0.2, 0.3, 0.4], "symvd": [0.15, 0.25, 0.35]}


def test_no_decision_before_every_core_configuration_has_three_runs_on_every_task(reference_collect):
    finals = {**CORE_LOW, "orbit_planar": [0.3, 0.4, 0.5], "equi_sac": [0.8, 0.9, 1.0]}
    assert reference_collect.decision(_two_tasks(finals, {**finals, "equi_sac": [0.8, 0.9]})) == []
    assert reference_collect.decision(_runs(finals)[lambda r: r.config != "symvd"]) == []


def test_a_control_far_ahead_changes_no_default_and_says_not_to_distil(reference_collect):
    lines = reference_collect.decision(
        _two_tasks({**CORE_LOW, "orbit_planar": [0.3, 0.4, 0.5], "equi_sac": [0.8, 0.9, 1.0]})
    )
    assert lines[0] == "No other configuration is ahead of: equi_sac."
    assert lines[1].startswith('The default stays distill="symmetric"')
    assert lines[2].startswith("The control (equi_sac) is ahead of every distilling configuration")


def test_the_default_changes_only_to_a_mode_ahead_of_every_distilling_configuration(reference_collect):
    finals = {**CORE_LOW, "orbit_planar": [0.7, 0.8, 0.9], "equi_sac": [0.5, 0.6, 0.7]}
    lines = reference_collect.decision(_two_tasks(finals))
    assert (
        lines[1] == 'The default changes: distill="orbit_planar" (orbit_planar is ahead of every other distilling one).'
    )
    assert lines[2] == "The control (equi_sac) is not ahead of every distilling configuration."
    # ahead of symvd but level with naive_equi: no change
    level = {**finals, "naive_equi": [0.7, 0.8, 0.9]}
    assert reference_collect.decision(_two_tasks(level))[1].startswith('The default stays distill="symmetric"')


def test_ahead_needs_every_task_on_its_side(reference_collect):
    """Far ahead on one task and a little behind on the other: the tasks' average may favour A, the rule does not."""
    runs = _two_tasks(
        {"a": [0.9, 0.95, 1.0, 0.9, 0.95], "b": [0.0, 0.05, 0.1, 0.0, 0.05]},
        {"a": [0.3, 0.4, 0.5, 0.6, 0.7], "b": [0.35, 0.45, 0.55, 0.65, 0.75]},
    )
    point, low, _ = reference_collect.probability_of_improvement(
        [
            runs[(runs.task == t) & (runs.config == "a")]["final"].to_numpy()
            for t in ("block_pulling", "object_picking")
        ],
        [
            runs[(runs.task == t) & (runs.config == "b")]["final"].to_numpy()
            for t in ("block_pulling", "object_picking")
        ],
    )
    assert point > 0.5 and low > 0.5  # the pooled interval alone would call A ahead
    assert reference_collect.ahead(runs, "a", "b") is False
    assert reference_collect.ahead(runs[runs.task == "block_pulling"], "a", "b") is True
    assert reference_collect.ahead(runs[runs.config != "b"], "a", "b") is None


REPO = SCRIPT.parents[2]


def test_the_resolution_of_the_rule_grows_with_the_difference_and_rarely_reads_noise(reference_collect):
    rate = reference_collect.detection_rate
    assert rate(0.0, 0.2, seeds=5, tasks=2, level=0.5, sims=100) <= 0.1  # no difference: rarely "ahead"
    assert rate(0.8, 0.05, seeds=3, tasks=2, level=0.5, sims=20) == 1.0  # far apart, little spread: always
    assert rate(0.2, 0.2, seeds=3, tasks=2, level=0.5, sims=100) < rate(0.2, 0.2, seeds=5, tasks=2, level=0.5, sims=100)
    finals = {c: [0.3, 0.5, 0.7] for c in reference_collect.CORE_CONFIGS}
    runs = pd.concat([_runs(finals), _runs(finals, task="object_picking")], ignore_index=True)
    table = reference_collect.resolution_table(runs, seed_counts=(3,), differences=(0.0, 0.4))
    assert "pooled standard deviation of the final reward, 30 runs of 10 task-configuration cells): 0.20" in table
    assert table.splitlines()[-1].startswith("| 3 | ")


def test_a_decision_is_provisional_while_the_seed_rule_has_seeds_to_come(reference_collect):
    close = {c: [0.4, 0.5, 0.6] for c in reference_collect.CORE_CONFIGS}  # all within 0.35: all get seeds 3-4
    runs = _runs(close)
    assert reference_collect.seeds_to_come(runs) == {"block_pulling": list(reference_collect.CORE_CONFIGS)}
    more = _runs({c: [0.4, 0.5, 0.6, 0.9, 0.9] for c in reference_collect.CORE_CONFIGS})
    assert reference_collect.seeds_to_come(more) == {}  # seeds 3-4 in (their values do not reopen the rule)
    apart = dict(close, equi_sac=[1.0, 1.0, 1.0], naive=[0.0, 0.0, 0.0])
    assert reference_collect.seeds_to_come(_runs(apart))["block_pulling"] == ["naive_equi", "symvd", "orbit_planar"]


def test_the_generated_blocks_are_filled_in_and_the_prose_is_kept(reference_collect):
    page = "Intro.\n<!-- collect.py: t -->\nold\n<!-- /collect.py: t -->\nProse after.\n"
    filled = reference_collect.fill_blocks(page, {"t": "| new |"})
    assert filled == "Intro.\n<!-- collect.py: t -->\n\n| new |\n\n<!-- /collect.py: t -->\nProse after.\n"
    assert reference_collect.fill_blocks(filled, {"t": "| new |"}) == filled  # filling twice changes nothing
    with pytest.raises(ValueError, match="exactly one '<!-- collect.py: other -->'"):
        reference_collect.fill_blocks(page, {"other": "x"})


def test_the_docs_show_the_committed_phase_1_runs(reference_collect, monkeypatch):
    """per_run.csv is what the committed run folders give, and the docs page shows its tables and its run count:
    merging finished runs without running collect.py and updating the page fails here."""
    monkeypatch.chdir(REPO)
    frames, specs = reference_collect.load_phase("phase1", 5)
    runs = reference_collect.per_run(pd.concat(frames.values(), ignore_index=True), specs)
    committed = pd.read_csv(REPO / "results/reference_budget/phase1/per_run.csv")
    key = ["task", "config", "seed"]
    pd.testing.assert_frame_equal(
        runs.sort_values(key).reset_index(drop=True),
        committed[runs.columns].sort_values(key).reset_index(drop=True),
        check_dtype=False,
    )
    page = (REPO / "docs/results/reference_budget.md").read_text()
    for path, filled in reference_collect.filled_pages("phase1", reference_collect.generated_tables(runs)).items():
        assert filled == path.read_text(), f"{path}'s tables are out of date: run collect.py --phases phase1 --docs"
    core = runs[runs.config.isin(reference_collect.CORE_CONFIGS)]
    seed_rule = reference_collect.configs_needing_seeds(
        core[core.seed < 3], reference_collect.CORE_CONFIGS, reference_collect.MORE_SEEDS_MARGIN, 3
    )
    planned = 30 + 2 * sum(len(configs) for configs in seed_rule.values())  # 3 seeds, then the seed rule's 3 and 4
    assert f"Finished so far: {len(core)} of the {planned} runs" in page
    assert f"with {len(core)} of its {planned} runs in" in (REPO / "README.md").read_text()
    assert f"({len(core)} of its {planned} runs so far" in (REPO / "docs/modules/symvd_sac.md").read_text()
