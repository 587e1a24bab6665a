"""The protocol file (TOML), validated on load.

``protocols/stoop-8s.toml`` is the paper's protocol (Sec. VI): 4 s flexion, 4 s extension,
10 cycles, 15 kg, three subjects, 1 kHz, the controller of eq. 14. Every key is checked: an
unknown key, a wrong type or an out-of-range value is one sentence naming the file and the key
path (exit status 2). SI units throughout; names carry their unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from exo_cli.config import from_mapping, merge, param, read_toml
from exo_cli.errors import ConfigError
from exo_cli.plant.sim.params import DEG, SimParams

Mode = Literal["closed-loop", "open-loop"]


@dataclass(frozen=True)
class TimingConfig:
    """The stoop cycle and the standing periods around it (paper Sec. VI)."""

    rate_hz: float = param(1000.0, "[P] Sec. V-B: 1000 Hz high-level control", unit="Hz", ge=100, le=5000)
    cycles: int = param(10, "[P] Sec. VI: 10 repetitions", unit="1", ge=1, le=10_000_000)
    flexion_s: float = param(4.0, "[P] Sec. VI: 4 s bending forward", unit="s", gt=0, le=60)
    extension_s: float = param(4.0, "[P] Sec. VI: 4 s extending", unit="s", gt=0, le=60)
    lead_in_s: float = param(
        2.0, "standing upright before the first cue: tare, then force ramp-in", unit="s", ge=0.5, le=60
    )
    lead_out_s: float = param(1.0, "standing after the last cycle", unit="s", ge=0.2, le=60)
    tare_s: float = param(0.5, "upright tare: IMU zero and load-cell offset, drive disabled", unit="s", gt=0, le=10)
    ramp_s: float = param(1.0, "force reference ramps in over this time after the tare", unit="s", ge=0, le=10)

    def __post_init__(self) -> None:
        if self.tare_s >= self.lead_in_s:
            raise ConfigError("timing.tare_s must be shorter than timing.lead_in_s")

    @property
    def cycle_s(self) -> float:
        return self.flexion_s + self.extension_s

    @property
    def duration_s(self) -> float:
        return self.lead_in_s + self.cycles * self.cycle_s + self.lead_out_s

    @property
    def n_ticks(self) -> int:
        return int(round(self.duration_s * self.rate_hz))


@dataclass(frozen=True)
class ImpedanceConfig:
    """Virtual impedance (paper eq. 12-14).

    Torque form (eq. 12-13): T_r = J_d (thdd_a - thdd_r) + B_d (thd_a - thd_r) + K_d s(th_a - th_r),
    F_r = T_r / r1. Force form (eq. 14): the same gains already divided by r1, in N:
    F_r = 200 sin(th_a) + 20 thd_a. Give one form: ``stiffness_n`` / ``damping_n_s_per_rad`` /
    ``inertia_n_s2_per_rad``, or ``stiffness_nm`` / ``damping_nm_s_per_rad`` /
    ``inertia_nm_s2_per_rad`` with ``r1_m``. ``stiffness_profile`` is ``sine`` (s = sin, eq. 14)
    or ``linear`` (s = identity, eq. 12).
    """

    stiffness_n: float | None = param(None, "[P] eq. 14: 200 N", unit="N", ge=0, le=2000)
    damping_n_s_per_rad: float | None = param(None, "[P] eq. 14: 20 N s/rad", unit="N s/rad", ge=0, le=500)
    inertia_n_s2_per_rad: float | None = param(
        None, "[P] eq. 12: J_d / r1 (0 in eq. 14)", unit="N s^2/rad", ge=0, le=100
    )
    stiffness_nm: float | None = param(None, "[P] eq. 12: K_d", unit="N m", ge=0, le=500)
    damping_nm_s_per_rad: float | None = param(None, "[P] eq. 12: B_d", unit="N m s/rad", ge=0, le=100)
    inertia_nm_s2_per_rad: float | None = param(None, "[P] eq. 12: J_d", unit="N m s^2/rad", ge=0, le=50)
    r1_m: float | None = param(None, "[P] eq. 13: cable moment arm r1", unit="m", gt=0, le=0.5)
    stiffness_profile: Literal["sine", "linear"] = param("sine", "[P] eq. 14 uses sin(theta)")
    theta_ref_rad: float = param(0.0, "[P] Sec. V-A: desired trajectory set to 0", unit="rad", ge=-1, le=3)

    def __post_init__(self) -> None:
        force = [self.stiffness_n, self.damping_n_s_per_rad, self.inertia_n_s2_per_rad]
        torque = [self.stiffness_nm, self.damping_nm_s_per_rad, self.inertia_nm_s2_per_rad]
        has_force = any(v is not None for v in force)
        has_torque = any(v is not None for v in torque)
        if has_force and has_torque:
            raise ConfigError("give the impedance in N (eq. 14) or in N m with r1_m (eq. 12-13), not both")
        if not has_force and not has_torque:
            raise ConfigError("stiffness_n (eq. 14) or stiffness_nm with r1_m (eq. 12-13) is missing")
        if has_torque and self.r1_m is None:
            raise ConfigError("r1_m is missing: eq. 13 needs the cable moment arm to turn N m into N")

    def force_gains(self) -> tuple[float, float, float]:
        """(inertia N s^2/rad, damping N s/rad, stiffness N): eq. 12 divided by r1 (eq. 13)."""
        if (
            self.stiffness_nm is not None
            or self.damping_nm_s_per_rad is not None
            or self.inertia_nm_s2_per_rad is not None
        ):
            r1 = float(self.r1_m)  # type: ignore[arg-type]
            return (
                (self.inertia_nm_s2_per_rad or 0.0) / r1,
                (self.damping_nm_s_per_rad or 0.0) / r1,
                (self.stiffness_nm or 0.0) / r1,
            )
        return (self.inertia_n_s2_per_rad or 0.0, self.damping_n_s_per_rad or 0.0, self.stiffness_n or 0.0)


@dataclass(frozen=True)
class PidConfig:
    """Discrete PID force loop: force error (N) in, motor shaft velocity reference (rad/s) out.

    Gains come from the design rule in :mod:`exo_cli.control.tuning` (crossover and phase margin
    against the modelled delays and the series stiffness); ``exo tune`` prints them.
    """

    kp_rad_s_per_n: float = param(0.0, "design rule, exo_cli.control.tuning", unit="rad/s/N", ge=0, le=1e3)
    ki_rad_s2_per_n: float = param(0.0, "design rule", unit="rad/s^2/N", ge=0, le=1e5)
    kd_rad_per_n: float = param(
        0.0, "design rule (0: the force plant is already an integrator)", unit="rad/N", ge=0, le=10
    )
    derivative_filter_hz: float = param(50.0, "first-order filter on the derivative", unit="Hz", gt=0, le=1000)
    output_limit_rad_s: float = param(
        1500 * 2 * math.pi / 60, "[P] the motor's nominal speed", unit="rad/s", gt=0, le=1000
    )
    slack_force_n: float = param(
        2.0,
        "a cable cannot push: below this measured force the loop neither pays cable out nor "
        "integrates a negative error (else a zero reference winds out slack while standing)",
        unit="N",
        ge=0,
        le=50,
    )


@dataclass(frozen=True)
class TransmissionConfig:
    """The rig's nameplate transmission, used by the open-loop (current-only) mode and by the
    PID design rule. The controller knows only these nominal values, never the plant's."""

    gear_ratio: float = param(36.0, "[P] Sec. VI", unit="1", gt=0)
    pulley_radius_m: float = param(0.05, "[P] Sec. VI", unit="m", gt=0)
    torque_constant_nm_per_a: float = param(0.2886, "[L] Yu et al., T-Mech 2020", unit="N m/A", gt=0)
    current_limit_a: float = param(
        15.0, "[E] host-side clamp of the open-loop current reference", unit="A", gt=0, le=50
    )


@dataclass(frozen=True)
class ControllerConfig:
    mode: Mode = param("closed-loop", "closed-loop: PID on the load cell; open-loop: current only")
    impedance: ImpedanceConfig = param(ImpedanceConfig(stiffness_n=200.0, damping_n_s_per_rad=20.0))
    pid: PidConfig = field(default_factory=PidConfig)
    transmission: TransmissionConfig = field(default_factory=TransmissionConfig)


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the plant-independent supervisor enforces (see :mod:`exo_cli.safety`)."""

    force_ref_limit_n: float = param(250.0, "force reference clamp [0, limit]", unit="N", gt=0, le=1500)
    max_force_n: float = param(300.0, "measured cable force above this: safety stop", unit="N", gt=0, le=1500)
    trunk_angle_min_rad: float = param(-30 * DEG, "trunk angle below this: safety stop", unit="rad", ge=-math.pi, le=0)
    trunk_angle_max_rad: float = param(140 * DEG, "trunk angle above this: safety stop", unit="rad", gt=0, le=math.pi)
    stop_hold_s: float = param(0.1, "a stop keeps sending mode 0 for this long", unit="s", ge=0.1, le=5)
    drive_timeout_s: float = param(0.010, "[P] design/rig-interface.md: no DriveStatus for 10 ms", unit="s", gt=0, le=1)
    imu_timeout_s: float = param(
        0.020, "[P] design/rig-interface.md: no valid IMU frame for 20 ms", unit="s", gt=0, le=1
    )
    max_counter_lag: int = param(
        5, "counter_echo lagging the sent counter by more frames: commands lost", unit="1", ge=1, le=100
    )
    follow_error_rad_s: float = param(
        30.0, "drive not following: |velocity_ref - velocity| above this ...", unit="rad/s", gt=0
    )
    follow_time_s: float = param(0.1, "... for this long while enabled in velocity mode", unit="s", gt=0, le=5)
    max_trunk_rate_rad_s: float = param(
        8.0, "a trunk does not turn faster: a larger IMU rate is a sensor fault", unit="rad/s", gt=0, le=100
    )
    max_angle_step_rad: float = param(
        0.1, "IMU angle jump between two ticks above this: sensor fault (100 rad/s at 1 kHz)", unit="rad", gt=0, le=3
    )
    force_check_min_n: float = param(
        40.0,
        "the load cell is cross-checked against the motor current above this current-implied force",
        unit="N",
        gt=0,
    )
    force_current_ratio_min: float = param(
        0.3,
        "measured / current-implied force below this (capstan and gear losses keep it within 0.4-2.6 "
        "for mu*Theta up to "
        "0.75, design/plant.md's 0.6 plus the +-20 % per cycle) ...",
        unit="1",
        gt=0,
        lt=1,
    )
    force_current_ratio_max: float = param(
        3.5, "... or above this: the load cell disagrees with the motor ...", unit="1", gt=1
    )
    force_check_time_s: float = param(
        0.2, "... for this long: load-cell fault (drift, saturation, unplugged)", unit="s", gt=0, le=5
    )
    max_force_rate_n_s: float = param(
        15000.0,
        "the chain cannot change force faster than its stiffness x the cable speed limit "
        "(17 N/mm x 0.22 m/s = 3.7 kN/s): "
        "a faster change is a slip, a break or a load-cell fault",
        unit="N/s",
        gt=0,
    )
    slack_force_n: float = param(5.0, "below this measured force the cable counts as slack ...", unit="N", ge=0, le=100)
    max_takeup_m: float = param(
        0.05, "... and reeling in more cable than this without force: broken or unhooked cable", unit="m", gt=0, le=1
    )

    def __post_init__(self) -> None:
        if self.force_ref_limit_n > self.max_force_n:
            raise ConfigError("safety.force_ref_limit_n must not exceed safety.max_force_n")


@dataclass(frozen=True)
class MotionConfig:
    """A subject's stoop motion (``design/plant.md``: subject means 90-110 deg, cycle-to-cycle
    SD 3-5 deg, cycle duration SD 0.1-0.3 s; the paper's mean peaks near 107 deg at 43 %)."""

    peak_angle_rad: float = param(107 * DEG, "[P] Fig. 13: mean peak near 107 deg", unit="rad", gt=0, le=2.6)
    peak_angle_sd_rad: float = param(4 * DEG, "[E] 3 to 5 deg cycle to cycle", unit="rad", ge=0, le=0.5)
    bottom_fraction: float = param(0.43, "[P] Fig. 13: the peak at about 43 % of the cycle", unit="1", gt=0.1, lt=0.9)
    pause_s: float = param(0.0, "[E] optional pause at the bottom to pick up the load", unit="s", ge=0, le=5)
    reaction_s: float = param(0.1, "[E] lag from the cue to the start of the motion", unit="s", ge=0, le=2)
    cycle_time_sd_s: float = param(0.2, "[E] 0.1 to 0.3 s cycle duration SD", unit="s", ge=0, le=1)
    irregularity_rad: float = param(
        1.0 * DEG,
        "[E] RMS of the unsmooth part of a real bend (band irregularity_hz), scaled by its progress",
        unit="rad",
        ge=0,
        le=0.2,
    )
    irregularity_hz: float = param(2.0, "[E] upper edge of the irregularity band (0.3 to this)", unit="Hz", gt=0, le=20)


@dataclass(frozen=True)
class Subject:
    id: str = param("", "subject id written in the trial file")
    body_mass_kg: float = param(78.0, "[L] 50th-percentile male (design/models.md)", unit="kg", gt=20, le=250)
    height_m: float = param(1.75, "[L] 50th-percentile male", unit="m", gt=1.0, le=2.5)
    motion: MotionConfig = field(default_factory=MotionConfig)
    #: per-subject overrides of the plant parameters (same keys as ``[plant]``)
    plant: dict[str, Any] = param({}, "per-subject plant parameters")

    def __post_init__(self) -> None:
        if not self.id or not all(c.isalnum() or c in "-_" for c in self.id):
            raise ConfigError(f"id must be a non-empty name of letters, digits, - or _, not {self.id!r}")


@dataclass(frozen=True)
class ProtocolBody:
    """The TOML file, key by key."""

    name: str = param("", "protocol name")
    description: str = param("", "free text")
    load_kg: float = param(15.0, "[P] Sec. VI: 15 kg", unit="kg", ge=0, le=100)
    timing: TimingConfig = field(default_factory=TimingConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plant: dict[str, Any] = param({}, "simulated plant parameters (exo_cli.plant.sim.params)")
    subjects: tuple[Subject, ...] = param((), "the subjects")

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError("name is missing")
        if not self.subjects:
            raise ConfigError("subjects is empty: give at least one [[subjects]] table")
        ids = [s.id for s in self.subjects]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise ConfigError(f"subjects has duplicate id {sorted(dup)[0]!r}")


@dataclass(frozen=True)
class Protocol:
    """A loaded protocol: the validated body, its source text and the plant parameters resolved
    per subject (protocol ``[plant]`` over the defaults, then the subject's ``plant`` table)."""

    path: Path
    text: str
    body: ProtocolBody
    sim_params: dict[str, SimParams]

    @property
    def name(self) -> str:
        return self.body.name

    @property
    def subjects(self) -> tuple[Subject, ...]:
        return self.body.subjects

    def subject(self, subject_id: str) -> Subject:
        for s in self.body.subjects:
            if s.id == subject_id:
                return s
        known = ", ".join(s.id for s in self.body.subjects)
        raise ConfigError(f"{self.path}: no subject {subject_id!r} (subjects: {known}).")


def resolve_sim_params(plant: dict[str, Any], subject: dict[str, Any], *, source: str, where: str) -> SimParams:
    """Protocol-level plant table overridden by the subject's, validated as :class:`SimParams`.
    An error names the table it comes from (``plant.`` or ``subjects[i].plant.``)."""
    from_mapping(SimParams, plant, source=source, where="plant")
    try:
        return from_mapping(SimParams, merge(plant, subject), source=source, where="plant")
    except ConfigError as err:
        raise ConfigError(str(err).replace(f"{source}: plant.", f"{source}: {where}.plant.", 1)) from None


def load_protocol(path: str | Path, overrides: dict[str, Any] | None = None) -> Protocol:
    """Read and validate a protocol file. ``overrides`` (dotted key paths, see
    :mod:`exo_cli.protocol.overrides`) win over it."""
    path = Path(path)
    data, text = read_toml(path, "protocol")
    return protocol_from_table(data, text, path, overrides)


def protocol_from_table(
    data: dict[str, Any], text: str, path: Path, overrides: dict[str, Any] | None = None
) -> Protocol:
    """Validate an already parsed protocol table (``text`` is what the trial file records)."""
    if overrides:
        from exo_cli.protocol.overrides import apply_overrides

        data = apply_overrides(data, overrides, source=str(path))
    body = from_mapping(ProtocolBody, data, source=str(path))
    sim = {
        s.id: resolve_sim_params(body.plant, s.plant, source=str(path), where=f"subjects[{i}]")
        for i, s in enumerate(body.subjects)
    }
    return Protocol(path=path, text=text, body=body, sim_params=sim)
