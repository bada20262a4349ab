"""Monte Carlo campaigns (``hsv campaign``): turbulence, model uncertainty and dispersions, flown in chunks.

Modules: :mod:`~hsv.campaign.dispersions` (the dispersion file and the per-run draws),
:mod:`~hsv.campaign.kernel` (the compiled closed loop), :mod:`~hsv.campaign.engine` (runs and
their outcomes), :mod:`~hsv.campaign.execute` (local worker processes or a Dask cluster),
:mod:`~hsv.campaign.outputs` (summary, parquet, report, figures, cases) and
:mod:`~hsv.campaign.cli` (the command). docs/campaigns.md is the user's guide.
"""
