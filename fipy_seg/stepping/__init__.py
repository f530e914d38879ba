"""Time stepping: the settings of every transient (settings) and the adaptive TR-BDF2 stepper
with its checkpoints (trbdf2). Plain numpy.
"""
