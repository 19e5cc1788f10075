"""The SB3 peer run: Stable-Baselines3's own tests with every SAC case repeated for SymVDSAC (and the CNN cases for
EquiCnnPolicy); no case may fail for SymVDSAC where it passes for SAC (``scripts/run_sb3_tests.py``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "run_sb3_tests.py"


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_sb3_test_suite_has_no_twin_failures(tmp_path):
    """~10 minutes on 2 cores once SB3's SAC outcomes are cached (~15 the first time; the sdist is fetched with
    pip from the package index)."""
    summary_path = tmp_path / "summary.json"
    run = subprocess.run(
        [sys.executable, str(SCRIPT), "--json", str(summary_path)], capture_output=True, text=True, check=False
    )
    assert summary_path.exists(), run.stdout[-3000:] + run.stderr[-3000:]
    summary = json.loads(summary_path.read_text())
    for mode in ("symvd", "equi"):
        assert summary[mode]["cases"] > 0, mode
        assert summary[mode]["counts"].get("passed", 0) > 0, mode
        assert summary[mode]["twin_failures"] == {}, (mode, summary[mode]["twin_failures"])
    assert summary["symvd"]["cases"] >= 100, "the SAC cases of SB3's suite were not all selected"
    assert run.returncode == 0, run.stdout[-3000:]
