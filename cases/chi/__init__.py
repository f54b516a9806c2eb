"""The χ* study of ``python -m cases.chi_stats`` (cases/chi_stats.py, the command and its
definitions), by job: :mod:`cases.chi.design` (the design, the runs' cases and folders,
launching and resuming them), :mod:`cases.chi.stats` (a run's measures, the per-χ*
statistics, the paired comparison) and :mod:`cases.chi.outputs` (the tables, figures
and commands of an output folder)."""
