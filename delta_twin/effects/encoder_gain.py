"""An encoder gain (scale) error: each motor's measured angle is (1 + gain_k) times its true angle.

An effect on the measurement, not on the dynamics, like ``encoder_offset``: a wrong resolution or
gear-ratio setting between a motor and its encoder scales the reading about the encoder's zero (motor
angle 0 of config/robot.yaml). The robot moves as commanded (torques and tool point are nominal with a
recorded command), but the encoder of motor k reports (1 + gain_k) q_k [rad]; what shows is a
measured-minus-commanded angle that grows with the angle (an offset is constant). Without a recorded
command the twin's command is rebuilt from the scaled readings, so ``true_motion`` undoes the scale
(angles, rates and accelerations alike) and the error shows at the tool point and in the torques.
"""
from __future__ import annotations

import numpy as np

from delta_twin.core.contract import ANGLE_CHANNELS, JOINTS, MOTOR_NAMES
from delta_twin.effects.base import Effect, Parameter, register

#: the gain parameter of each angle channel: gain_a for motor_a (q_a), ...
GAIN_PARAMETERS = {ch: f"gain_{joint}" for ch, joint in zip(ANGLE_CHANNELS, JOINTS)}


@register
class EncoderGain(Effect):
    name = "encoder_gain"
    summary = "scale error of each motor's measured angle (encoder resolution / gear-ratio setting)"
    acts_on_measurement = True
    parameters = tuple(Parameter(p, "-", -0.5, 0.5, doc=f"measured / true angle of {motor}, less 1")
                       for p, motor in zip(GAIN_PARAMETERS.values(), MOTOR_NAMES))
    # for diagnose: the three gains, linear in the angle residual with a recorded command (forward differences
    # are exact there, and cost no plant run); the start of 1e-3 only sets their scale
    fit_parameters = tuple(GAIN_PARAMETERS.values())
    fit_start = {p: 1e-3 for p in GAIN_PARAMETERS.values()}
    # CHOSEN: the smallest gain worth reporting, 1e-4: over the paper's largest stroke (70 deg, 1.22 rad) it
    # reads the angle 0.12 mrad off at its end, the size of encoder_offset's smallest offset worth reporting
    fit_significant = {p: 1e-4 for p in GAIN_PARAMETERS.values()}

    def _gains(self) -> np.ndarray:
        return np.array([self.params[p] for p in GAIN_PARAMETERS.values()])

    def measured(self, channel: str, values: np.ndarray) -> np.ndarray:
        """The encoder's reading: (1 + gain) x the true angle on q_a, q_b, q_c [rad]; other channels unchanged."""
        if channel in GAIN_PARAMETERS:
            return values * (1.0 + self.params[GAIN_PARAMETERS[channel]])
        return values

    def rigid_loads(self, motion) -> None:
        """None: acts on the measurement only: no loads on the robot."""
        return None

    def true_motion(self, command):
        """A command rebuilt from scaled readings is scaled too: the robot moved along q / (1 + gain), its rates
        and accelerations scaled alike."""
        from delta_twin.core.trajectory import JointCommand

        k = 1.0 + self._gains()
        return JointCommand(command.t, command.q / k, command.dq / k, command.ddq / k)

    def generalized_force(self, state) -> np.ndarray:
        return np.zeros(len(state.v))
