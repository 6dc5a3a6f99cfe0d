# pre-commit install, once per clone: then every commit runs what CI's lint job runs
# (make lint), on the staged files. The rev is the ruff in .venv and in
# .github/constraints/lint.txt (tests/test_ci_config.py keeps the three equal).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff-check
        files: ^(msmctl|tests|benchmarks)/
      - id: ruff-format
        files: ^(msmctl|tests|benchmarks)/
