"""An encoder (calibration) offset: each motor's measured angle sits a constant offset_k off its true angle.

An effect on the measurement, not on the dynamics: the robot moves as commanded (torques and
tool point are nominal), but the encoder of motor k reports q_k + offset_k [rad] (a zero
reference set off by a mounting or homing error). ``generalized_force`` is therefore zero and
``measured`` adds the offsets to the motor-angle channels (q_a, q_b, q_c); see
``Effect.acts_on_measurement`` and docs/effects.md ("effects on the measurement").
"""
from __future__ import annotations

import math

import numpy as np

from delta_twin.core.contract import ANGLE_CHANNELS, JOINTS, MOTOR_NAMES
from delta_twin.effects.base import Effect, Parameter, register

#: the offset parameter of each angle channel: offset_a_rad for motor_a (q_a), ...
OFFSET_PARAMETERS = {ch: f"offset_{joint}_rad" for ch, joint in zip(ANGLE_CHANNELS, JOINTS)}


@register
class EncoderOffset(Effect):
    name = "encoder_offset"
    summary = "constant offset of each motor's measured angle (encoder zero / calibration error)"
    acts_on_measurement = True
    parameters = tuple(Parameter(p, "rad", -math.pi, math.pi, doc=f"measured minus true angle of {motor}")
                       for p, motor in zip(OFFSET_PARAMETERS.values(), MOTOR_NAMES))
    # for diagnose: the three offsets, linear in the angle residual (forward differences are exact);
    # the start of 1 mrad only sets their scale. Their runs cost no plant run (the motion is unchanged)
    fit_parameters = tuple(OFFSET_PARAMETERS.values())
    fit_start = {p: 1e-3 for p in OFFSET_PARAMETERS.values()}
    # smallest offset worth reporting: 0.1 mrad moves the tool point by about 50 um through the 0.5 m
    # crank (five times a tracker's 10 um noise) and is 8 counts of a 19-bit encoder
    fit_significant = {p: 1e-4 for p in OFFSET_PARAMETERS.values()}

    def measured(self, channel: str, values: np.ndarray) -> np.ndarray:
        """The encoder's reading: true angle + offset on q_a, q_b, q_c [rad]; other channels unchanged."""
        if channel in OFFSET_PARAMETERS:
            return values + self.params[OFFSET_PARAMETERS[channel]]
        return values

    def rigid_loads(self, motion) -> None:
        """None: acts on the measurement only: no loads on the robot."""
        return None

    def true_motion(self, command):
        """A command rebuilt from offset encoders is offset too: the robot moved along q - offset (rates unchanged)."""
        from delta_twin.core.trajectory import JointCommand

        offsets = np.array([self.params[p] for p in OFFSET_PARAMETERS.values()])
        return JointCommand(command.t, command.q - offsets, command.dq, command.ddq)

    def generalized_force(self, state) -> np.ndarray:
        return np.zeros(len(state.v))
