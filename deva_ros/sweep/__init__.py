"""Sweeps and Monte-Carlo studies of the closed loop on Dask (the ``sweep`` executable).

``spec`` turns the command line into members (one closed-loop scenario each), ``chunk`` runs
a chunk of members through the batch path on a worker and reduces it to per-member metrics
(``metrics``; the table's columns: ``columns``), ``engine`` hands the chunks to a Dask
cluster, ``store`` keeps the results folder (chunks as they finish, the table,
``sweep.json``: a ``SweepRecord``), ``report`` sums a table up and ``figures`` draws it.
"""
