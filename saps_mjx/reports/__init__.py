"""Reports written from episode rows: ``run_report`` (one study: summary.csv, a success-vs-distance
plot, report.md) and ``sweep_report`` (a parameter sweep: sweep_summary.csv, parameter plots,
heatmaps, the Pareto front, report.md with the recommendation). ``tables`` and ``figures`` hold the
markdown, number formatting and plotting helpers both use."""
