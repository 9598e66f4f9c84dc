"""Grasping: grasp selection, the gripper model, tactile grasp force control and grasp execution."""
