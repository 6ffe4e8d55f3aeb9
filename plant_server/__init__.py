"""Pybullet digital twin of the knuckle boom crane (issue 4). Must not import rt_controller."""
