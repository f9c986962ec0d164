# pre-commit: `pip install -e '.[dev]' && pre-commit install`, then the hooks run on each commit
# (`pre-commit run --all-files` for the whole tree).  Every hook is local and installed from PyPI
# (pre-commit-hooks, ruff): no hook repository has to be cloned from elsewhere.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check --fix (lint, import order; config in pyproject.toml)
        entry: ruff check --fix --force-exclude
        language: python
        additional_dependencies: ["ruff>=0.17.8,<0.18"]  # as in pyproject.toml's test and dev extras
        types_or: [python, pyi]
        require_serial: true
      - id: trailing-whitespace
        name: trim trailing whitespace
        entry: trailing-whitespace-fixer
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [text]
        exclude: ^benchmarks/results/
      - id: end-of-file-fixer
        name: fix end of files
        entry: end-of-file-fixer
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [text]
        exclude: ^benchmarks/results/
      - id: check-toml
        name: check toml
        entry: check-toml
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [toml]
      - id: check-yaml
        name: check yaml
        entry: check-yaml
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [yaml]
      - id: check-added-large-files
        name: check for added large files
        entry: check-added-large-files  # default limit 500 kB (the largest tracked file: 250 kB)
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
