"""Statistics over per-episode rows, shared by the run report and the sweep report.

Modules, in the order they build on each other:

- ``rows``: grouping, parameter columns, arms and the common-random-numbers pairing key;
- ``intervals``: Wilson intervals for success, percentile bootstrap intervals for means;
- ``significance``: McNemar, Wilcoxon, Fisher, Mann-Whitney, Holm and effect sizes on arrays;
- ``summaries``: one summary row per group (counts, rates, intervals, means);
- ``comparisons``: every method or arm against a baseline, paired on common random numbers;
- ``trends``: success against perturbation distance;
- ``recommendation``: the Pareto front and the pre-screening advice for an intervention budget;
- ``chains``: the SAPS paper's CALVIN long-horizon columns.

Everything is pure and returns plain Python values; undefined statistics are NaN (never a warning
or an exception), and bad arguments raise a one-line ValueError.
"""
