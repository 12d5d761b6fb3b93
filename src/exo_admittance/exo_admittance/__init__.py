"""Joint-space admittance model (paper eqs. 15-16) and the low-level PD law."""
