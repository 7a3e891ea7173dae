"""Simulator layer: Crazyflie parameters, dynamics, evader field, geometry. Knows nothing of tasks."""
