"""Numerical foundations: linear algebra, triangular factors (one and running QR), Riccati, running cases, output files.

Imports nothing of ioc but :mod:`ioc.errors` (docs/design.md §6.1).
"""
