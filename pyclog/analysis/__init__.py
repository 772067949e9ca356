"""Statistics and figures of the paper (Ma et al. 2018, figures 2-6) from stored runs.

    from pyclog.analysis import analyze, main
    analyze(records, "out/")          # records: pyclog.results.store.read_runs(path) -> dict of every number
    main(["runs.h5", "--out", "out"])  # the `pyclog analyze` command

Modules: records (grouping by D, theta, N), distributions (P(s), Wilson intervals, peak, bootstrap),
fits (geometric tail, power law, <s>(D) forms and AIC/BIC, logistic critical angle), survival
(Kaplan-Meier with censored runs), summary (per-configuration and per-series numbers), figures,
pipeline (analyze: the numbers, figures and files), report (report.md), command (`pyclog analyze`).
"""

from pyclog.analysis.command import add_arguments, main
from pyclog.analysis.distributions import size_histogram, wilson_interval
from pyclog.analysis.fits import (
           compare_mean_size_models,
           fit_divergent,
           fit_exponential_square,
           geometric_fit,
           logistic_threshold_fit,
           power_law_fit,
)
from pyclog.analysis.pipeline import analyze
from pyclog.analysis.records import Configuration, Sample, group_runs, load_records
from pyclog.analysis.report import render_report
from pyclog.analysis.survival import kaplan_meier, km_median

__all__ = ["analyze", "main", "add_arguments", "render_report", "load_records", "group_runs", "Configuration",
           "Sample", "size_histogram", "wilson_interval", "geometric_fit", "power_law_fit", "fit_divergent",
           "fit_exponential_square", "compare_mean_size_models", "logistic_threshold_fit", "kaplan_meier",
           "km_median"]
