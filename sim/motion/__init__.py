"""Motion generation: the sg-recording/1 format, a kinematic human, participants, gestures.

Nothing here imports torch or mujoco; recordings are plain numpy arrays in .npz files.
"""
