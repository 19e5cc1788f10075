"""The notebooks run end to end (nbclient) at tiny settings, on the real environments and components."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient
from test_experiments import small_results

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def execute(name: str, env: dict[str, str], monkeypatch) -> nbformat.NotebookNode:
    for key, value in {"OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", **env}.items():
        monkeypatch.setenv(key, value)  # the kernel inherits this process's environment
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    resources = {"metadata": {"path": str(NOTEBOOKS)}}
    NotebookClient(notebook, timeout=300, kernel_name="python3", resources=resources).execute()
    return notebook


def outputs(notebook: nbformat.NotebookNode) -> str:
    texts = []
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            texts.append(output.get("text", "") + str(output.get("data", {}).get("text/markdown", "")))
    return "\n".join(texts)


def test_quickstart_trains_a_symvd_student(monkeypatch):
    tiny = {
        "SYMVD_NB_TIMESTEPS": "12",
        "SYMVD_NB_EVAL_FREQ": "6",
        "SYMVD_NB_EVAL_EPISODES": "1",
        "SYMVD_NB_DEMO_EPISODES": "2",
        "SYMVD_NB_OBS_SIZE": "32",
        "SYMVD_NB_MAX_EPISODE_STEPS": "4",
        "SYMVD_NB_BATCH_SIZE": "4",
    }
    text = outputs(execute("quickstart.ipynb", tiny, monkeypatch))
    assert "teacher reward (measured on its 2 demonstration episodes)" in text and "final lambda" in text
    assert "R_avg" in text and ("lambda moved" in text or "flat" in text)  # the lambda panel is explained


def test_quickstart_describes_the_teacher_it_uses():
    import json

    from sb3_symvd.experiments import get_preset

    intro = "".join(json.loads((NOTEBOOKS / "quickstart.ipynb").read_text())["cells"][0]["source"])
    bias_mode = get_preset("cpu").teacher_for("block_reaching").get("bias_mode")
    assert f"{bias_mode}* bias" in intro or f"{bias_mode} bias" in intro


def test_results_notebook_draws_the_figures(tmp_path, monkeypatch):
    csv = tmp_path / "seven_task" / "distillation.csv"
    csv.parent.mkdir()
    small_results().to_csv(csv, index=False)
    figures = tmp_path / "figures"
    settings = {
        "SYMVD_NB_RESULTS": f"{csv} {tmp_path / 'missing' / 'orbit.csv'}",
        "SYMVD_NB_GENERALISATION": str(tmp_path / "missing"),
        "SYMVD_NB_FIGURES": str(figures),
    }
    notebook = execute("results.ipynb", settings, monkeypatch)
    assert "| SymVD |" in outputs(notebook)
    assert "orbit.csv not found" in outputs(notebook)
    assert (figures / "seven_task_distillation.png").is_file()
    assert (figures / "seven_task_distillation_aggregate.png").is_file()
    images = [o for c in notebook.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) == 2


def test_notebooks_are_committed_without_outputs():
    for name in ("quickstart.ipynb", "results.ipynb"):
        notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
        assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code")
