"""Plots of planned trajectories and servo runs (paper §4), the tools under ``vplan figures``.

``run_metrics`` derives the plotted quantities from logged arrays (numpy only);
``figures`` builds matplotlib figures from arrays and saves them atomically. Neither
reads files: ``vplan_cli.io`` does, and ``vplan_cli.cli.figures_cmd`` wires them up.
"""
