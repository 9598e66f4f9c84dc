"""Meso-scale assembly under uncertainty (seed 000): mechanics, robust primitives, planner.

Public entry point: ``plan_assembly(task, bounds) -> MesoPlan`` (SI at the boundary).
"""

from control_worker.meso.params import MesoParams, MesoUncertainty
from control_worker.meso.planner import MesoPlan, MesoTask, SlotGeometry, plan_assembly

__all__ = ["MesoParams", "MesoPlan", "MesoTask", "MesoUncertainty", "SlotGeometry", "plan_assembly"]
