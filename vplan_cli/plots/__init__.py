"""Plots of planned trajectories and servo runs (paper §4), the tools under ``vplan figures``.

``run_metrics`` derives the plotted quantities from logged arrays (numpy only);
``figures`` builds matplotlib figures from arrays and saves them atomically; ``drawing``
turns run logs, trajectories and the scene into every figure, the paper's by number, and the
numbers behind them (``draw_figures``, ``measure_run``). None reads files: ``vplan_cli.io``
does, and ``vplan_cli.cli.figures_cmd`` parses, calls ``draw_figures`` and reports.
"""
