"""Pushing: the pusher–slider model, the family-of-modes MPC, delay compensation, trajectories, push planning and execution."""
