"""The plant's parameters, each with its unit, range and source: the keys of a protocol's
``[plant]`` table, of a subject's ``plant`` table and of a plant file's ``[plant]``.

Tags (``design/plant.md``): [P] stated in the paper, [L] literature (source named), [E] an
engineering estimate (range given), [D] derived here. Defaults are the nominal values; a protocol
overrides any of them (``[plant.cable] mu = 0.15``) and each subject may override them again:
:func:`resolve_sim_params` validates those tables into :class:`SimParams`.

A schema only (it imports config, errors and units), at the bottom of the layers with the other
file schemas, so that the protocol (which validates its plant tables when it is read), the
simulated plant, the rig's emulator, the twin's plant files and sweeps share one definition
without the protocol depending on the simulator. :mod:`exo_cli.plant.sim.params` re-exports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from exo_cli.config import from_mapping, merge, param
from exo_cli.errors import ConfigError
from exo_cli.units import DEG, RPM

YU_TMECH_2020 = "[L] Yu et al., IEEE/ASME T-Mech 2020, Table II (the lab's motor)"
YU_RAL_2019 = "[L] Yu et al., IEEE RA-L 2019 (same actuator platform)"


@dataclass(frozen=True)
class MotorParams:
    """Motor, gearbox and pulley."""

    torque_constant_nm_per_a: float = param(0.2886, YU_TMECH_2020, unit="N m/A", gt=0)
    rotor_inertia_kg_m2: float = param(8.95e-5, YU_TMECH_2020, unit="kg m^2", gt=0)
    extra_inertia_kg_m2: float = param(1e-5, "[E] gearbox and pulley at the motor shaft", unit="kg m^2", ge=0)
    viscous_nm_s_per_rad: float = param(
        3e-4,
        "[E] 1e-4 to 1e-3 (the table's 0.08 is not a shaft value)",
        unit="N m s/rad",
        ge=0,
        spread=(1e-4, 1e-3),
    )
    coulomb_nm: float = param(0.02, "[E] 0.01 to 0.05", unit="N m", ge=0, spread=(0.01, 0.05))
    friction_smoothing_rad_s: float = param(
        1.0, "[E] velocity over which Coulomb friction and gear losses change sign", unit="rad/s", gt=0
    )
    nominal_torque_nm: float = param(2.0, "[P] Sec. V-B (2.165 in the lab's table)", unit="N m", gt=0)
    nominal_speed_rad_s: float = param(1500 * RPM, "[P] Sec. VI, 1500 rpm", unit="rad/s", gt=0)
    gear_ratio: float = param(36.0, "[P] Sec. V-B and VI, 36:1", unit="1", gt=0)
    pulley_radius_m: float = param(0.05, "[P] Sec. VI", unit="m", gt=0)
    gear_efficiency_driving: float = param(0.90, "[E] planetary gearbox, motor driving the load", unit="1", gt=0, le=1)
    gear_efficiency_backdriven: float = param(0.85, "[E] load back-driving the motor", unit="1", gt=0, le=1)
    backlash_rad: float = param(
        0.8 * DEG, "[E] 0.2 to 1.5 deg at the gearbox output", unit="rad", ge=0, spread=(0.2 * DEG, 1.5 * DEG)
    )

    @property
    def inertia_kg_m2(self) -> float:
        return self.rotor_inertia_kg_m2 + self.extra_inertia_kg_m2


@dataclass(frozen=True)
class DriveParams:
    """The drive's inner loops (DSP board) and the CAN link to it."""

    loop_rate_hz: float = param(20_000.0, YU_RAL_2019 + ": velocity PID at 20 kHz", unit="Hz", gt=0, le=100_000)
    current_bandwidth_hz: float = param(2000.0, "[E] 1 to 3 kHz, first order", unit="Hz", gt=0, spread=(1000.0, 3000.0))
    current_limit_a: float = param(18.0, "[E] peak 15 to 22 A", unit="A", gt=0)
    current_noise_a: float = param(0.01, "[E] the drive's current measurement noise, RMS", unit="A", ge=0, le=1)
    velocity_bandwidth_hz: float = param(100.0, "[E] 50 to 200 Hz velocity PI", unit="Hz", gt=0, spread=(50.0, 200.0))
    velocity_integral_ratio: float = param(
        0.2, "[E] PI zero at this fraction of the velocity bandwidth", unit="1", ge=0, le=1
    )
    velocity_limit_rad_s: float = param(
        1500 * RPM, "[P] nominal speed; the drive clamps its reference", unit="rad/s", gt=0
    )
    can_delay_s: float = param(
        0.0015, "[E] 1 to 2 ms host-to-drive transport", unit="s", ge=0, le=0.02, spread=(0.001, 0.002)
    )
    sensor_delay_s: float = param(
        0.0015,
        "[E] 1 to 2 ms drive-to-host transport: DriveStatus and DriveSensors (the load cell) come back "
        "over CAN (design/rig-interface.md)",
        unit="s",
        ge=0,
        le=0.02,
        spread=(0.001, 0.002),
    )


@dataclass(frozen=True)
class CableParams:
    """Bowden cable: capstan friction with a smooth friction state, compliance, slack.

    [L: Kaneko et al. 1991; Agrawal, Peine, Yao, IEEE T-RO 2010; Chen, Wang, Xu, IEEE TIE 2013;
    Do et al., MSSP 2014 (smooth Dahl-type transition)]"""

    mu: float = param(0.10, "[E] 0.05 to 0.2 sheath friction coefficient", unit="1", ge=0, le=1, spread=(0.05, 0.2))
    sheath_bend_rad: float = param(
        math.pi,
        "[E] total sheath bend pi/2 to 2 pi",
        unit="rad",
        ge=0,
        le=4 * math.pi,
        spread=(0.5 * math.pi, 2.0 * math.pi),
    )
    sheath_bend_cycle_variation: float = param(0.2, "[E] per-cycle +-20 % of the bend", unit="1", ge=0, lt=1)
    slip_distance_m: float = param(
        1.5e-3, "[E] delta, 0.5 to 3 mm between branches", unit="m", gt=0, spread=(0.5e-3, 3e-3)
    )
    stiffness_n_per_m: float = param(
        40_000.0, "[E] k_b 40 N/mm (20 to 60)", unit="N/m", gt=0, spread=(20_000.0, 60_000.0)
    )
    pretension_n: float = param(10.0, "[E] T0 5 to 20 N at zero stretch", unit="N", ge=0, spread=(5.0, 20.0))
    initial_slack_m: float = param(1.0e-3, "[E] slack when donned, before the controller takes it up", unit="m", ge=0)


@dataclass(frozen=True)
class InterfaceParams:
    """Continuum mechanism, braces and soft tissue between the load cell and the back."""

    stiffness_low_n_per_m: float = param(
        3000.0,
        "[L] Schiebl et al., Sensors 2025; Yandell et al., JNER 2017: 2 to 5 N/mm at low load",
        unit="N/m",
        gt=0,
        spread=(2000.0, 5000.0),
    )
    stiffening_per_m: float = param(
        60.0, "[D] tangent stiffness k_low + a F: 15 N/mm at 200 N (10 to 20 N/mm)", unit="1/m", ge=0
    )
    stiffness_scale: float = param(
        1.0,
        "[E] per subject x0.5 to x2 (scales the tangent stiffness at every force)",
        unit="1",
        ge=0.1,
        le=10,
        spread=(0.5, 2.0),
    )
    damping_n_s_per_m: float = param(
        300.0, "[L] 100 to 500 N s/m, same sources", unit="N s/m", ge=1, spread=(100.0, 500.0)
    )
    bending_ratio: float = param(
        0.6, "[E] gamma: mechanism bending / trunk angle, 0.4 to 0.8", unit="1", ge=0, le=1.5, spread=(0.4, 0.8)
    )
    cable_per_bend_m_per_rad: float = param(
        0.0523 / (100 * DEG), "[P] Sec. VI-A: 5.23 cm of cable for 100 deg", unit="m/rad", gt=0
    )


@dataclass(frozen=True)
class ImuParams:
    """Trunk IMU (sensor fusion output streamed over serial)."""

    rate_hz: float = param(500.0, "[E] 100 to 500 Hz (rig default 500 Hz)", unit="Hz", gt=0, le=2000)
    latency_s: float = param(0.010, "[E] 5 to 15 ms", unit="s", ge=0, le=0.2, spread=(0.005, 0.015))
    angle_noise_rad: float = param(
        0.1 * DEG, "[E] pitch noise 0.05 to 0.2 deg RMS", unit="rad", ge=0, spread=(0.05 * DEG, 0.2 * DEG)
    )
    dynamic_error_rad: float = param(
        2.0 * DEG, "[E] slowly varying error 1 to 3 deg RMS", unit="rad", ge=0, spread=(1.0 * DEG, 3.0 * DEG)
    )
    dynamic_error_hz: float = param(0.2, "[E] bandwidth of the slowly varying error", unit="Hz", gt=0)
    gyro_noise_density: float = param(
        0.0075 * DEG, "[E] 0.005 to 0.01 deg/s/sqrt(Hz)", unit="rad/s/sqrt(Hz)", ge=0, spread=(0.005 * DEG, 0.01 * DEG)
    )
    acceleration_noise_rad_s2: float = param(2.0 * DEG, "[E] differentiated gyro, RMS", unit="rad/s^2", ge=0)
    mount_offset_rad: float = param(
        1.0 * DEG, "[E] 0 to 2 deg, removed by the upright tare", unit="rad", ge=-0.2, le=0.2
    )


@dataclass(frozen=True)
class LoadCellParams:
    """Load cell at the exoskeleton end of the cable, read by the drive's ADC."""

    full_scale_n: float = param(890.0, "[E] 445 to 890 N full scale", unit="N", gt=0, spread=(445.0, 890.0))
    noise_rms_n: float = param(0.3, "[E] 0.1 to 0.5 N RMS", unit="N", ge=0, spread=(0.1, 0.5))
    offset_n: float = param(1.5, "[E] amplifier zero offset, removed by the tare", unit="N")
    # thermal zero drift: the zero moves with the temperature of the bridge and its amplifier,
    # which warm up towards a steady rise after the device is switched on (first order):
    # drift(t) = drift_n (1 - exp(-t / warm_up_tau_s)), |drift_n| <= zero_tempco x FS x rise
    zero_tempco_fs_per_k: float = param(
        1.5e-4,
        "[L] HBM, 'Temperature coefficient of the zero point' (TK0): modern force transducers below "
        "0.05 %/10 K of the rated force; [E] a miniature cell with its amplifier 0.005 to 0.03 % FS/K",
        unit="1/K",
        ge=0,
        le=1e-3,
    )
    warm_up_rise_k: float = param(
        5.0,
        "[E] 2 to 10 K: the cell and amplifier warm up next to the motor, drive and the back",
        unit="K",
        ge=0,
        le=40,
    )
    warm_up_tau_s: float = param(
        600.0, "[E] 5 to 20 min thermal time constant of a small cell and its housing", unit="s", gt=0, le=7200
    )
    drift_n: float | None = param(
        None,
        "[D] settled zero drift; unset: drawn per subject, uniform within +-zero_tempco x full_scale x "
        "rise (0.67 N at the defaults, at most 2.7 N over the ranges: design/plant.md's +-0.5 to 2 N)",
        unit="N",
        ge=-100,
        le=100,
    )
    resolution_bits: int = param(16, "[E] 16-bit ADC over +-full scale", unit="bit", ge=8, le=32)
    lowpass_hz: float = param(
        30.0, "[E] 20 to 50 Hz first-order filter in the drive; 0 = none", unit="Hz", ge=0, spread=(20.0, 50.0)
    )

    @property
    def drift_bound_n(self) -> float:
        """The largest settled drift the temperature coefficient allows."""
        return self.zero_tempco_fs_per_k * self.full_scale_n * self.warm_up_rise_k


@dataclass(frozen=True)
class IntegrationParams:
    """How the plant is integrated: the physics substep divides the drive's loop period."""

    substeps_per_drive_period: int = param(1, "[D] 1 is accurate (see tests); 2 halves the step", unit="1", ge=1, le=64)


@dataclass(frozen=True)
class SimParams:
    """Everything the simulated plant needs."""

    motor: MotorParams = field(default_factory=MotorParams)
    drive: DriveParams = field(default_factory=DriveParams)
    cable: CableParams = field(default_factory=CableParams)
    interface: InterfaceParams = field(default_factory=InterfaceParams)
    imu: ImuParams = field(default_factory=ImuParams)
    load_cell: LoadCellParams = field(default_factory=LoadCellParams)
    integration: IntegrationParams = field(default_factory=IntegrationParams)

    def __post_init__(self) -> None:
        m = self.motor
        if m.gear_efficiency_backdriven > 1 / m.gear_efficiency_driving:
            raise ConfigError("motor.gear_efficiency_backdriven cannot exceed 1/driving efficiency")


def resolve_sim_params(plant: dict[str, Any], subject: dict[str, Any], *, source: str, where: str) -> SimParams:
    """A protocol-level plant table overridden by a subject's, validated as :class:`SimParams`.

    The protocol-level table is checked on its own first, so an error in it names ``plant.``;
    an error the subject's table brings in names ``{where}.plant.`` (``subjects[i].plant.``).
    ``source`` (the file) starts the message.
    """
    from_mapping(SimParams, plant, source=source, where="plant")
    try:
        return from_mapping(SimParams, merge(plant, subject), source=source, where="plant")
    except ConfigError as err:
        raise ConfigError(str(err).replace(f"{source}: plant.", f"{source}: {where}.plant.", 1)) from None


def plant_spread(key: str) -> tuple[float, float]:
    """design/plant.md's range of the dotted [plant] key ``key`` (its field's ``spread``)."""
    section, _, name = key.partition(".")
    part = getattr(SimParams(), section, None)
    if part is not None and is_dataclass(part):
        for g in fields(part):
            if g.name == name and g.metadata.get("spread") is not None:
                lo, hi = g.metadata["spread"]
                return float(lo), float(hi)
    raise KeyError(f"{key} has no spread (design/plant.md's range) in exo_cli.plant.sim.params")
