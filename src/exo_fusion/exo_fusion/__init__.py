"""Kalman filter-based F/T sensor fusion with sensor-reduction compensation.

The math of Sun, Shen, Rosen (IEEE RA-L 2021) §II-III as pure modules:
:mod:`.sensors` (sets, H), :mod:`.kinematics` (eqs. 1-2), :mod:`.kalman`
(eqs. 4-14), :mod:`.compensation` (eqs. 20-26), :mod:`.metrics`
(eqs. 27-28), :mod:`.params` (the parameter contract).
"""
