"""The FiPy backend: FiPy's import and solver suite (suite), FiPy internals read in one place
(compat), MPI ranks (parallel), the scheme as FiPy terms (terms), and the FiPy stage solver
of the TR-BDF2 controller for the chute and the fed layers (engine). The only package that
imports FiPy.
"""
