"""The README's demo (``python -m sb3_symvd.demo``) at a tiny budget: one run folder and the learning curve."""

from sb3_symvd import demo


def test_demo_writes_its_run_and_curve_directly_under_out(tmp_path, capsys):
    assert demo.main(["--steps", "10", "--demo-episodes", "2", "--eval-freq", "10", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "learning_curve.png").is_file()
    assert (tmp_path / "run" / "done.json").is_file() and not (tmp_path / "runs").exists()
    assert "R_target" in capsys.readouterr().out
