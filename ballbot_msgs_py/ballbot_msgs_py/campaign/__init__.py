"""Campaigns: many generated scenarios run as real ROS graphs, with statistics and plots.

Layers: :mod:`.spec` (the validated campaign file) and :mod:`.generator` (seeded scenario
generation) are pure; :mod:`.runner` executes one run as a ``ballbot run`` subprocess;
:mod:`.execution` sends runs to a local pool or a Dask cluster; :mod:`.results` and
:mod:`.plots` turn per-run results into ``results.csv``, ``summary.md`` and PNG figures.
"""
