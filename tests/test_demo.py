"""The README's demo (``python -m sb3_symvd.demo``) at a tiny budget: one run folder and the learning curve."""

import json

import pandas as pd
import pytest

from sb3_symvd import demo


def test_demo_writes_its_run_and_curve_directly_under_out(tmp_path, capsys):
    assert demo.main(["--steps", "10", "--demo-episodes", "2", "--eval-freq", "10", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "learning_curve.png").is_file()
    assert (tmp_path / "run" / "done.json").is_file() and not (tmp_path / "runs").exists()
    assert "R_target" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_with_defaults_releases_the_teacher_once_above_target(tmp_path):
    """The README's claim (about 12 min on 2 busy cores): the student beats R_target and lambda ends below 0.5."""
    assert demo.main(["--out", str(tmp_path)]) == 0
    progress = pd.read_csv(tmp_path / "run" / "progress.csv")
    teacher = json.loads((tmp_path / "run" / "done.json").read_text())["teacher_reward"]
    last = progress.iloc[-1]
    assert last["eval_reward"] > 1.05 * teacher and last["lambda"] < 0.5
