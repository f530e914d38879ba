"""What a solve returns and how it leaves the program: the grid a result lives on (grid), the
result classes, size statistics and the bed (result), NPZ/JSON and CSV files (storage),
VTU/PVD files (pvd, vtu), pyvista inspection (vtkview) and figures (figures).
"""
