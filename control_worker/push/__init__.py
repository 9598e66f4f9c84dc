"""Pushing: the pusher–slider model, the family-of-modes MPC, delay compensation.

Also trajectories, identification, push planning and execution.
"""
