"""The dynamics plant: the Pinocchio model (``model``) and the plant loop (``loop``)."""
from delta_twin.plant.loop import Plant, simulate

__all__ = ["Plant", "simulate"]
