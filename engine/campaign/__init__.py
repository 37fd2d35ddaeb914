"""Campaigns: a grid and random samples of run configs, run on Dask, one
Parquet row per sample, resumable; and their report.

``run_campaign(spec, out_dir, ...)`` is the one entry point (the CLI's
``eadc campaign`` and, later, the server call it); ``write_campaign_report``
turns a results folder into figures and a Markdown summary.
"""
from .runner import RESULTS_FILE, run_campaign
from .spec import CampaignSpec, Sample, SpecError, load_spec, parse_spec, plan

__all__ = ["RESULTS_FILE", "CampaignSpec", "Sample", "SpecError", "load_spec", "parse_spec", "plan",
           "run_campaign"]
