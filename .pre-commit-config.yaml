# pre-commit install: the linter and the type checker before each commit, from the project's own .venv
# (make lint installs them there), so that the hooks need no network and match CI's versions
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (the public modules)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
