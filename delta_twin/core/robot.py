"""The robot's numbers (geometry, masses, material), typed and frozen; no files, no ROS."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

from delta_twin.core.errors import ConfigError


@dataclass(frozen=True)
class RobotParams:
    """The robot's numbers, SI, named as in the paper (see config/robot.yaml for sources)."""

    l0_m: float
    platform_radius_m: float
    crank_length_m: float
    crank_mass_kg: float
    crank_diameter_m: float
    rod_length_m: float
    rod_mass_kg: float
    rod_diameter_m: float
    rod_spacing_m: float
    platform_mass_kg: float
    tool_point_offset_m: float
    payload_mass_kg: float
    payload_radius_m: float
    payload_height_m: float
    rotor_inertia_kg_m2: float
    youngs_modulus_Pa: float
    density_kg_m3: float
    poisson_ratio: float
    gravity_m_s2: float

    @property
    def base_radius_m(self) -> float:
        """R: distance from O to each motor axis (R = l0 + r)."""
        return self.l0_m + self.platform_radius_m

    @classmethod
    def from_config(cls, cfg: Mapping) -> "RobotParams":
        """From the merged YAML mapping (its ``robot`` section); delta_twin.io.config calls this once."""
        r = cfg["robot"]
        try:
            return cls(
                l0_m=float(r["base"]["l0_m"]),
                platform_radius_m=float(r["base"]["platform_radius_m"]),
                crank_length_m=float(r["crank"]["length_m"]),
                crank_mass_kg=float(r["crank"]["mass_kg"]),
                crank_diameter_m=float(r["crank"]["diameter_m"]),
                rod_length_m=float(r["rod"]["length_m"]),
                rod_mass_kg=float(r["rod"]["mass_kg"]),
                rod_diameter_m=float(r["rod"]["diameter_m"]),
                rod_spacing_m=float(r["rod"]["spacing_m"]),
                platform_mass_kg=float(r["platform"]["mass_kg"]),
                tool_point_offset_m=float(r["platform"]["tool_point_offset_m"]),
                payload_mass_kg=float(r["payload"]["mass_kg"]),
                payload_radius_m=float(r["payload"]["radius_m"]),
                payload_height_m=float(r["payload"]["height_m"]),
                rotor_inertia_kg_m2=float(r["motor"]["rotor_inertia_kg_m2"]),
                youngs_modulus_Pa=float(r["material"]["youngs_modulus_Pa"]),
                density_kg_m3=float(r["material"]["density_kg_m3"]),
                poisson_ratio=float(r["material"]["poisson_ratio"]),
                gravity_m_s2=float(r["gravity_m_s2"]),
            )
        except KeyError as exc:
            raise ConfigError(f"robot config is missing key {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"robot config has a non-numeric value: {exc}") from exc
