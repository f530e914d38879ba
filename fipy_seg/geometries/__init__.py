"""The geometries and their public solve_* functions: the chute (chute), what the bounded heap
and the cone share as fed flowing layers (fed_layer), the bounded heap (heap) and the
conical heap (cone).
"""
