"""cases: scenes (TOML) and the studies that turn runs into results and figures.

A package so that studies import each other as modules (``from cases import fe2_study``)
and run as ``python -m cases.<study>`` (``python cases/<study>.py`` works as well once
fe2dem is installed). ``biaxial_rev.toml`` is package data: the default case of
``fe2dem run`` (:func:`coupling.case.default_case`).
"""
