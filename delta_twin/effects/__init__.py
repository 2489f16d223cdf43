"""Physical effects the plant can switch on; each lives in its own module (see base.py)."""
from delta_twin.effects.base import EFFECTS, Effect, Parameter, available_effects, build_effects, effect_class, register  # noqa: F401

__all__ = ["EFFECTS", "Effect", "Parameter", "available_effects", "build_effects", "effect_class", "register"]
