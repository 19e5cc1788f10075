# pre-commit install   (then every commit runs these; `pre-commit run --all-files` runs them once)
# Local hooks: they run the ruff and mypy of the environment (pip install -e ".[test]"), the versions CI uses.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --fix
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (sb3_symvd/, pyproject.toml's [tool.mypy])
        entry: python -m mypy
        language: system
        pass_filenames: false
        files: ^sb3_symvd/
