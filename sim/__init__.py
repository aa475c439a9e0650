"""Simulated plants: a rigid-body model for fast tests and the PyBullet robot on a CAN bus."""
