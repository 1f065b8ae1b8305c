"""The benchmarks: each module is one benchmark, run from the repository root as ``python -m benchmarks.NAME``.

Each writes its results as JSON (and its plots as PNG) into a working folder, ``benchmark-results/`` unless
told otherwise (the committed ones are in ``benchmarks/results/``), with the run record of
``benchmarks/_provenance.py``, and owns the layout of its tables in the README and docs (its ``SECTIONS``),
which ``python -m benchmarks.report`` collects and writes. What more than one benchmark uses lives in
``benchmarks/common.py``; a benchmark imports that and ``_provenance``, not another benchmark's helpers.
"""
