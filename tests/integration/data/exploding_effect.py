"""A deliberately broken user effect (tests only): its force becomes infinite after t = 0.05 s."""
import numpy as np

from delta_twin.effects.base import Effect, Parameter, register


@register
class ExplodingEffect(Effect):
    name = "exploding_test_effect"
    parameters = (Parameter("t_explode_s", "s", 0.0),)

    def generalized_force(self, state):
        f = np.zeros(len(state.v))
        if state.t > self.params["t_explode_s"]:
            f[state.model.u_v[0]] = np.inf
        return f
