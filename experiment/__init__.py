"""The experiment stage: the seed's Sec. 5 reproduced and extended, as REPORT.md, figures and experiment.json.

* :mod:`experiment.run` — :func:`run_experiment`, every stage in order, the files written together.
* :mod:`experiment.analysis` — eigenvalues and w → p gains of the frozen loops.
* :mod:`experiment.cases` — the H∞, robustness and Monte Carlo cases and the pool that runs them.
* :mod:`experiment.figures` and :mod:`experiment.report` — the PNGs and REPORT.md, from data only.
* ``python -m experiment DESIGN.json`` — the command line (``docs/experiment.md``: what it runs).
"""
from .analysis import memberships_at, path_analysis, performance_output, vertex_analysis
from .cases import (BASELINES, MC_SPREAD, ROBUST_FACTORS, Case, hinf_cases, mc_params, monte_carlo_cases,
                    robustness_cases, run_cases, summarize_mc)
from .report import render_report
from .run import SCHEMA, export_docs, run_experiment

__all__ = ["BASELINES", "Case", "MC_SPREAD", "ROBUST_FACTORS", "SCHEMA", "export_docs", "hinf_cases", "mc_params",
           "memberships_at", "monte_carlo_cases", "path_analysis", "performance_output", "render_report",
           "robustness_cases", "run_cases", "run_experiment", "summarize_mc", "vertex_analysis"]
