"""The FiPy backend: FiPy's import and solver suite (suite), FiPy internals read in one place
(compat), MPI ranks (parallel), the discretisation as FiPy terms (terms), implicit Euler
with sweeps (stepper), and the chute and fed-layer transients on FiPy meshes (engine). The
only package that imports FiPy.
"""
