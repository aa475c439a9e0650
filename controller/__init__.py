"""The path follower of Pitkänen et al. as pure functions and one stateful PathFollower.

Imports numpy, scipy and filterpy only: no CAN, no clocks, no files, no printing.
"""
