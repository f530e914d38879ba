"""Time stepping: the settings of every transient (settings), the engines its implicit
stages are solved on, each holding its own settings (engines), what a run does besides
stepping (trackers: steady stop, frames, bed layers, progress, checkpoints) and the one
adaptive TR-BDF2 controller (trbdf2). Plain numpy.
"""
