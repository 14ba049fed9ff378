"""The benchmark report: statistics, figures and a Markdown report over the tidy results table.

    from priorzoo.report import load_results, write_report, collect_meta
    write_report(load_results("bench/results.csv"), Path("bench/report"), meta=collect_meta(cmd))

or, from the command line, `priorzoo figures RESULTS --out DIR`.
"""

from priorzoo.report.figures import format_frames, plot_curves, save_figure, variant_colors
from priorzoo.report.report import collect_meta, final_success_table, load_results, write_report
from priorzoo.report.stats import (
    aggregate_metrics,
    bootstrap_mean_ci,
    curve_summary,
    final_scores,
    frames_to_threshold,
    improvement_table,
    iqm,
    probability_of_improvement,
    probability_of_improvement_ci,
    stratified_bootstrap_ci,
    validate_results,
)

__all__ = ["aggregate_metrics", "bootstrap_mean_ci", "collect_meta", "curve_summary", "final_scores",
           "final_success_table", "format_frames", "frames_to_threshold", "improvement_table", "iqm",
           "load_results", "plot_curves", "probability_of_improvement",
           "probability_of_improvement_ci", "save_figure", "stratified_bootstrap_ci", "validate_results",
           "variant_colors", "write_report"]  # fmt: skip
