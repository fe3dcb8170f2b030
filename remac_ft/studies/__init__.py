"""Benchmark studies as data: a YAML spec under ``studies/`` expands into a graph of jobs
(base -> finetune -> evaluation cell) that an engine runs locally or on a Ray cluster,
skipping what is done (results on disk, or the committed results file) and never running one
job twice (claim files). One engine in place of the hand-written runners benchmarks/ held.

    remac-ft study run NAME [stage=S] [executor=local|ray] [jobs=N]
    remac-ft study status NAME
    remac-ft study report NAME

Modules: ``spec`` (schema and validation), ``graph`` (jobs and where they write),
``cells`` (what is measured), ``claims`` (who runs what), ``executors`` (local pool, Ray),
``engine`` (the scheduler), ``report`` (pooling, results files, markdown, targets),
``rows`` (the method_comparison.json row schema and merge), ``grid`` (the REMAC study's grid
stages), ``figures`` (measurements recorded into a results file: the Kinetix pilot),
``cli`` (the commands). docs/studies.md is the user's page.
"""
