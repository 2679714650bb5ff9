"""Simulation: the batched kernel and its reference, maneuvers, controllers, the closed loop."""
