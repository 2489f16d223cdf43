"""Physical effects the plant can switch on; each lives in its own module (see base.py)."""
from delta_twin.effects.base import (  # noqa: F401
    EFFECTS, Effect, FitSpec, Parameter, available_effects, build_effects, builtin_effects, effect_class, register)

__all__ = ["EFFECTS", "Effect", "FitSpec", "Parameter", "available_effects", "build_effects", "builtin_effects",
           "effect_class", "register"]
