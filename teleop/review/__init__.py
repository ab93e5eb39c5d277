"""``teleop review``: look back at finished runs and sweeps.

* :mod:`~teleop.review.folders`: what a path is (a run folder or a sweep folder), run labels,
  loading a run folder.
* :mod:`~teleop.review.table`: plain-text tables and compact values.
* :mod:`~teleop.review.runs`: comparing run folders: the metrics table, the overlaid figures,
  ``compare.rrd``.
* :mod:`~teleop.review.figures`: the runs' colours, those of the comparison figures.
* :mod:`~teleop.review.sweep`: a sweep folder's summary (``results.parquet``).

Only :mod:`teleop.commands.review` imports this package.
"""
