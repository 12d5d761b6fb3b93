"""Bringup of one arm's graph: drivers, fusion, admittance, PD bridge (and emulators)."""
