"""Dose: the lamp model, line of sight, the LP's grids, the dose planner (the cover LP and
its methods), the independent audit and its visibility polygons, the compensation pass
and the dose picture (``dose.png``).

This file imports nothing: importing :mod:`planning.dose.audit` must not load the LP
planner (``tests/test_audit.py``).
"""
