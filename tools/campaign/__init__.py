"""Verification campaigns: one firmware against many sampled plant, sensor and bus variations.

A campaign file (:mod:`tools.campaign.spec`) names base scenarios, varied quantities with their
distributions, a run count, a seed and per-run requirements. Each run is one closed-loop
scenario (:func:`tools.cosim.engine.run_scenario`) whose sampled values and seeds depend only on the
campaign seed and the run index (numpy ``SeedSequence``), so the result table
(:mod:`tools.campaign.table`) is the same bit for bit whatever executes it
(:mod:`tools.campaign.engine`: in process, a local Dask cluster or any Dask scheduler). The
report (:mod:`tools.campaign.report`) gives pass rates with confidence intervals, the worst runs
as replayable scenario files and the quantities that drive each failure.
"""
