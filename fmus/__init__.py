"""FMU sources and build scripts: the 6-DOF stage (FMI 3.0, casadi export) and a two-mass stage (FMI 2.0, C).

Build with ``python -m fmus.build``; see ``fmus/README.md``.
"""
