"""The band study of ``python -m cases.band_study`` (cases/band_study.py, the command and
its definitions), by job: :mod:`cases.band.measure` (strains, the band, the angles, a
run folder's fields), :mod:`cases.band.draw` (the figures), :mod:`cases.band.analysis`
(a run into band.json / band.md, runs compared into compare.json / compare.md) and
:mod:`cases.band.tiny` (the ``--tiny`` and ``--tiny-rev`` runs)."""
