"""State, neighbour list, integrator and backends."""

from .simulation import BlowUpError, Simulation

__all__ = ["BlowUpError", "Simulation"]
