"""Physical parameters of the mobile manipulator, as a validated configuration section.

The defaults are `shared/REFERENCE_SYSTEM.md`: a 500 kg vehicle carrying a 3-link, 125 kg arm with a 25 kg
payload at its 1.9 m reach (650 kg in all). They are rendered into the URDF that Pinocchio loads
(`hil.model.urdf`), so a user may either edit these numbers or point the model at a URDF of their own.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from hil.config.base import ConfigModel

Positive = Annotated[float, Field(gt=0.0)]
NonNegative = Annotated[float, Field(ge=0.0)]
Vec3 = tuple[float, float, float]


class VehicleParams(ConfigModel):
    """The vehicle body: a uniform box whose frame origin O lies in the plane of the suspension mounts."""

    mass: Annotated[float, Field(gt=0.0, le=1e5)] = 500.0  # kg
    size: tuple[Positive, Positive, Positive] = (2.6, 1.6, 0.6)  # m, length x width x height
    com: Vec3 = (0.0, 0.0, 0.3)  # m, in the vehicle frame (above O)


class LinkParams(ConfigModel):
    """One arm link: a slender rod (or, for the turret, a cylinder) of uniform density."""

    mass: Annotated[float, Field(gt=0.0, le=1e4)]  # kg
    length: Annotated[float, Field(gt=0.0, le=20.0)]  # m
    radius: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05  # m, only for the axial inertia


class ArmParams(ConfigModel):
    """The 3-joint arm: yaw turret, shoulder pitch, elbow pitch; payload as a point mass at the tip."""

    mount: Vec3 = (0.6, 0.0, 0.6)  # m, joint 1 on the deck, in the vehicle frame
    turret: LinkParams = LinkParams(mass=35.0, length=0.30, radius=0.15)
    upper_arm: LinkParams = LinkParams(mass=50.0, length=1.0)
    forearm: LinkParams = LinkParams(mass=40.0, length=0.9)
    payload_mass: NonNegative = 25.0  # kg
    # joint position limits, rad (yaw, shoulder, elbow); pitch joints are positive upwards
    lower: Vec3 = (-3.0, -1.2, -2.9)
    upper: Vec3 = (3.0, 1.9, 0.2)


class RobotParams(ConfigModel):
    """Everything the URDF is rendered from."""

    vehicle: VehicleParams = VehicleParams()
    arm: ArmParams = ArmParams()
