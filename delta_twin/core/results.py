"""What a plant run produces, as plain arrays (no ROS, no Pinocchio)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from delta_twin.core.contract import PAPER_CHANNELS


@dataclass
class PlantResult:
    """One run of the plant, sampled at the output rate.

    t [s] (N,); q [rad], dq [rad/s], ddq [rad/s^2] motor motion (N, 3); tau [N m] driving
    torques T_A, T_B, T_C (N, 3); p [m], v [m/s], a [m/s^2] motion of P in `base` (N, 3).
    ``info`` holds per-effect reports and integrator statistics.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    scenario: str = "reference"
    info: dict = field(default_factory=dict)

    def channel(self, name: str) -> np.ndarray:
        """Scalar series for a paper channel: |r_P|, |v_P|, |a_P| (magnitudes) or T_A/B/C."""
        if name == "r_P":
            return np.linalg.norm(self.p, axis=1)
        if name == "v_P":
            return np.linalg.norm(self.v, axis=1)
        if name == "a_P":
            return np.linalg.norm(self.a, axis=1)
        if name in ("TA", "TB", "TC"):
            return self.tau[:, "ABC".index(name[1])]
        raise KeyError(f"unknown channel '{name}' (known: {', '.join(PAPER_CHANNELS)})")
