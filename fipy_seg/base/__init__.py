"""Base: argument checks (checks), versions, the paper's reference values (paper) and atomic
file writes (atomic). Imports nothing else of fipy_seg.
"""
