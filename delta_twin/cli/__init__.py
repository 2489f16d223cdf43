"""The ``delta-twin`` command (``python -m delta_twin``)."""
from delta_twin.cli.main import main

__all__ = ["main"]
