"""The one discretisation: bounded, sum-preserving face fluxes of the percolation coupling
(pairflux), the flowing layer's cell balances, residuals, Jacobians and column solves
(flowing_layer), the chute's cell systems (chute_cells), graded cell sizes (grading). Plain
numpy/scipy.
"""
