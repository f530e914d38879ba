"""Linear and nonlinear algebra: Newton's method with damping and scaled residuals, restarted
GMRES (newton), block-tridiagonal sparsity patterns (sparse).
"""
