# pre-commit install  (then every commit runs ruff with the rules of pyproject.toml [tool.ruff])
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff
        args: [--fix]
