# Git hooks: `pip install pre-commit && pre-commit install`; then every commit runs these on the
# files it changes (`pre-commit run --all-files` for the whole tree). Every hook installs from PyPI
# (language: python), with the versions requirements-ci.txt pins, so the hooks and CI agree.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check (pyproject.toml [tool.ruff.lint])
        entry: ruff check --fix --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.8"]
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format (pyproject.toml [tool.ruff.format])
        entry: ruff format --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.8"]
        types_or: [python, pyi]
        require_serial: true
      - id: trailing-whitespace
        name: trim trailing whitespace
        entry: trailing-whitespace-fixer
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [text]
        # Markdown ends a line with two spaces for a hard line break; motion capture files are data
        args: [--markdown-linebreak-ext=md]
        exclude: \.bvh$
      - id: end-of-file-fixer
        name: end files with one newline
        entry: end-of-file-fixer
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [text]
        exclude: (^benchmarks/results/|\.bvh$)
      - id: check-yaml
        name: check yaml
        entry: check-yaml
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [yaml]
      - id: check-toml
        name: check toml
        entry: check-toml
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [toml]
      - id: check-added-large-files
        name: no large files added
        entry: check-added-large-files
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        # the shipped pose sets and priors (nrdf_manifolds/assets/) are up to 7 MB
        args: [--maxkb=8192]
      - id: check-merge-conflict
        name: no merge conflict markers
        entry: check-merge-conflict
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        types: [text]
