"""Reporting: scores and what is written about them, in plain Python (no Ray, no torch).

``metrics`` (aggregates and bootstrap intervals, numbers only), ``references`` (the
reference scores under ``byot_ray/data/``), ``scoring`` (the normalisers and the end-of-run
results table, shared by the run, ``offline_pd`` and the report), ``paper_tables`` (the
paper's Tables VI/VII beside ours), ``analysis`` (runs read from MLflow, the figures) and
``report`` (the per-game table and the ``python -m byot_ray.report`` command)."""
