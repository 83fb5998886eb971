"""``vplan sweep``: Monte Carlo studies of the method over a grid of cases, on Dask.

``spec`` (the spec file and its grid of cases), ``case`` (one case, run in a worker),
``store`` (the resumable results table), ``report`` (summary and plots), ``runner``
(the Dask plumbing and the progress bar).
"""
