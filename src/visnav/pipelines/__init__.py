"""Jobs that wire a world or a dataset to the robot's algorithms and write a run folder.

This is the only layer (with the CLI above it) that hands ground truth to evaluation.
"""
