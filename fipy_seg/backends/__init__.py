"""Engines that solve the schemes' equations outside plain numpy.
"""
