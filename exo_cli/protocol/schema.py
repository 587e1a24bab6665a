"""The protocol file (TOML), key by key.

``protocols/stoop-8s.toml`` is the paper's protocol (Sec. VI): 4 s flexion, 4 s extension,
10 cycles, 15 kg, three subjects, 1 kHz, the controller of eq. 14. Every key is checked: an
unknown key, a wrong type or an out-of-range value is one sentence naming the file and the key
path (exit status 2). SI units throughout; names carry their unit. The ``[plant]`` tables are the
one exception: this schema keeps them as tables, since their keys are the simulated plant's
(:mod:`exo_cli.plant.sim.params`); :mod:`exo_cli.protocol.load` checks them when it loads a file.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Literal

from exo_cli.config import from_mapping, param
from exo_cli.errors import ConfigError
from exo_cli.units import DEG

Mode = Literal["closed-loop", "open-loop"]
ReferenceKind = Literal["impedance", "chirp", "multisine", "steps"]
#: reference kinds that prescribe the force (bench experiments): the impedance law is off
BENCH_KINDS: tuple[str, ...] = ("chirp", "multisine", "steps")

#: a rest spends this long between its ramp-down and its re-zero: 0.5 s paying out a few mm of
#: cable (exo_cli.run.loop.RestPlan), the rest with the drive disabled while the cable settles
REST_SETTLE_S = 4.0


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
    block_cycles: int = param(
        0,
        "cycles per block: after each block but the last the subject rests standing (rest_s) and the "
        "load cell is re-zeroed with the drive disabled; 0 = one block, no rests (the paper's protocol)",
        unit="1",
        ge=0,
        le=10_000,
    )
    rest_s: float = param(
        0.0,
        "standing rest between blocks: the force ramps down (ramp_s), the drive is disabled, the load "
        "cell is re-zeroed over the last tare_s of the pause, the force ramps back in (ramp_s)",
        unit="s",
        ge=0,
        le=600,
    )

    def __post_init__(self) -> None:
        if self.tare_s >= self.lead_in_s:
            raise ConfigError("timing.tare_s must be shorter than timing.lead_in_s")
        if (self.block_cycles > 0) != (self.rest_s > 0):
            raise ConfigError("timing.block_cycles and timing.rest_s go together: give both (or neither)")
        if self.rest_s > 0 and self.rest_s < self.min_rest_s:
            raise ConfigError(
                f"timing.rest_s must be at least {self.min_rest_s:g} s: a ramp down and a ramp in "
                f"(ramp_s each), {REST_SETTLE_S:g} s for the cable to settle with the drive disabled, and "
                "the re-zero (tare_s)"
            )

    @property
    def min_rest_s(self) -> float:
        return 2.0 * self.ramp_s + REST_SETTLE_S + self.tare_s

    @property
    def has_rests(self) -> bool:
        return self.block_cycles > 0 and self.rest_s > 0 and self.cycles > self.block_cycles

    @property
    def n_rests(self) -> int:
        """Rests between blocks (none after the last block)."""
        return (self.cycles - 1) // self.block_cycles if self.has_rests else 0

    def cycle_start_s(self, c: int) -> float:
        """Cue of cycle ``c`` (from 0); ``c = cycles``: the end of the last cycle."""
        rests = min(c // self.block_cycles, self.n_rests) if self.has_rests else 0
        return self.lead_in_s + c * self.cycle_s + rests * self.rest_s

    def cue_times_s(self) -> list[float]:
        """The cues of every cycle and the end of the last (``cycles + 1`` values)."""
        return [self.cycle_start_s(c) for c in range(self.cycles + 1)]

    def rest_start_s(self, j: int) -> float:
        """Start of rest ``j`` (from 0): the end of cycle ``(j + 1) block_cycles - 1``."""
        c = (j + 1) * self.block_cycles
        return self.lead_in_s + c * self.cycle_s + j * self.rest_s

    @property
    def cycle_s(self) -> float:
        return self.flexion_s + self.extension_s

    @property
    def duration_s(self) -> float:
        return self.lead_in_s + self.cycles * self.cycle_s + self.n_rests * self.rest_s + self.lead_out_s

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
    min_tension_n: float = param(
        8.0,
        "[E] closed loop: the force reference is held at least here, above the largest load-cell "
        "zero offset expected (+-5 N: thermal drift design/plant.md +-0.5 to 2 N, and margin), so "
        "an offset never lets the loop pay the cable out into slack; 0 = no floor",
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
class ReferenceConfig:
    """Where the force reference comes from (design/metrics.md "Bench experiments").

    ``impedance`` (the default): the virtual impedance of ``[controller.impedance]``, eq. 12-14.
    The bench kinds prescribe the reference as a function of time instead (the wearer stands
    still or the device is on a fixture; :mod:`exo_cli.control.reference`), around
    ``bias_n`` with peak deviation ``amplitude_n``, one excitation per protocol cycle of
    ``timing.flexion_s + timing.extension_s``: ``chirp`` a logarithmic sweep from
    ``f_start_hz`` to ``f_stop_hz``; ``multisine`` ``tones`` log-spaced harmonics of the cycle
    between the same frequencies (Schroeder phases); ``steps`` ``bias_n + amplitude_n`` during
    phase 0 (``flexion_s``) and ``bias_n - amplitude_n`` during phase 1 (``extension_s``) and
    before and after the cycles.
    """

    kind: ReferenceKind = param("impedance", "impedance: eq. 14; else a prescribed bench excitation")
    bias_n: float = param(80.0, "[E] mid-range operating force of the stoop (peak reference 200 N)", unit="N", ge=0)
    amplitude_n: float = param(40.0, "[E] +-50 % of the bias: large signal, the cable never slack", unit="N", ge=0)
    f_start_hz: float = param(0.1, "[E] below the slowest stoop content (1/8 s)", unit="Hz", gt=0, le=100)
    f_stop_hz: float = param(
        30.0,
        "[E] well above the expected force bandwidth, below the 30 Hz load-cell filter's stop band",
        unit="Hz",
        gt=0,
        le=200,
    )
    tones: int = param(24, "[E] multisine: log-spaced harmonics of the cycle", unit="1", ge=1, le=64)

    def __post_init__(self) -> None:
        if self.kind in ("chirp", "multisine") and self.f_stop_hz <= self.f_start_hz:
            raise ConfigError("controller.reference.f_stop_hz must be above controller.reference.f_start_hz")


@dataclass(frozen=True)
class ControllerConfig:
    mode: Mode = param("closed-loop", "closed-loop: PID on the load cell; open-loop: current only")
    impedance: ImpedanceConfig = param(ImpedanceConfig(stiffness_n=200.0, damping_n_s_per_rad=20.0))
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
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
    force_current_gain_max: float = param(
        2.5,
        "... the load cell reads low only if also below (implied - motor friction) / this: the most "
        "current-implied force per N at the load cell, reeling in (design/plant.md: capstan exp(0.75) / "
        "gear 0.90 = 2.35; the ratio's 0.4 above) ...",
        unit="1",
        gt=1,
    )
    force_current_gain_min: float = param(
        1 / 2.6,
        "... and high only if the signed implied force is also below this x F - motor friction: the least, "
        "back-driven (gear 0.85 x capstan exp(-0.75) = 0.40; the ratio's 2.6 above) ...",
        unit="1",
        gt=0,
        lt=1,
    )
    force_check_coulomb_nm: float = param(
        0.05,
        "... the motor friction: its Coulomb part, carried by the current at any force (design/plant.md: "
        "0.01-0.05 N m, its top; 36 N of cable force through 36:1 and 0.05 m) ...",
        unit="N m",
        ge=0,
        le=1,
    )
    force_check_viscous_nm_s_per_rad: float = param(
        1e-3,
        "... plus its viscous part x |motor velocity| (design/plant.md: 1e-4 to 1e-3 N m s/rad, its top) ...",
        unit="N m s/rad",
        ge=0,
        le=0.1,
    )
    force_check_max_cable_speed_m_s: float = param(
        0.02,
        "... up to this cable speed (design/plant.md: the stoop moves the cable at most 1-2 cm/s, 14.4 rad/s "
        "at the motor, 10 N of viscous friction; faster motion is no stoop's and earns no more) ...",
        unit="m/s",
        ge=0,
        le=0.22,
    )
    force_check_time_s: float = param(
        0.2,
        "... for this long: load-cell fault (drift, saturation, unplugged); longer than the rotor's "
        "inertial transients at reversals and slack take-up (a few ms), which the allowance leaves out",
        unit="s",
        gt=0,
        le=5,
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
    taut_force_n: float = param(
        10.0,
        "... until the measured force rises above this (hysteresis: a load-cell offset that holds a "
        "broken cable's reading near slack_force_n cannot reset the take-up count) ...",
        unit="N",
        ge=0,
        le=200,
    )
    tare_max_motion_rad: float = param(
        5 * DEG,
        "the trunk angle may span at most this during the upright tare (IMU noise 0.05-0.2 deg RMS and a "
        "slow fusion error, design/plant.md, stay well inside it): else the drive is not enabled",
        unit="rad",
        gt=0,
        le=0.5,
    )
    tare_max_angle_rad: float = param(
        20 * DEG,
        "... and its mean must be within this of 0 (upright; the IMU mounting offset is 0-2 deg): else not upright",
        unit="rad",
        gt=0,
        le=1.0,
    )
    max_takeup_m: float = param(
        0.05, "... and reeling in more cable than this without force: broken or unhooked cable", unit="m", gt=0, le=1
    )

    def __post_init__(self) -> None:
        if self.force_ref_limit_n > self.max_force_n:
            raise ConfigError("safety.force_ref_limit_n must not exceed safety.max_force_n")
        if self.taut_force_n < self.slack_force_n:
            raise ConfigError("safety.taut_force_n must not be below safety.slack_force_n")


@dataclass(frozen=True)
class StreamConfig:
    """The trial's LSL outlet (exo_cli.stream.lsl; ``exo run-trial --stream-decimate`` overrides)."""

    decimate: int = param(
        1, "stream every n-th control tick (1: the control rate; 10 at 1 kHz: 100 Hz)", unit="1", ge=1, le=1000
    )


@dataclass(frozen=True)
class MotionConfig:
    """A subject's stoop motion (``design/plant.md``: subject means 90-110 deg, cycle-to-cycle
    SD 3-5 deg, cycle duration SD 0.1-0.3 s; the paper's mean peaks near 107 deg at 43 %).
    ``kind = "stand"``: the simulated wearer stands still the whole trial (bench experiments;
    a protocol with a bench reference sets it for every subject)."""

    kind: Literal["stoop", "stand"] = param("stoop", "stoop cycles on the cues, or standing still")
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


#: what a protocol is for: ``trial`` (stoop cycles or a bench excitation, the drive assists) or
#: ``mvc`` (maximal voluntary contractions for EMG normalisation, design/emg.md: the drive is never
#: enabled, the device must not move; the runner enforces it)
ProtocolKind = Literal["trial", "mvc"]
EMG_SIDES: tuple[str, ...] = ("left", "right")
#: a vertebral level: C1-C7, T1-T12, L1-L5, S1-S5 (design/emg.md: "level (vertebra, e.g. L1, L3)")
_LEVEL = re.compile(r"^(C[1-7]|T([1-9]|1[0-2])|L[1-5]|S[1-5])$")


@dataclass(frozen=True)
class EmgChannel:
    """One surface-EMG channel of the montage (design/emg.md "Montage"). The label names the
    stream's channel; data carry the labels, never a person's name."""

    label: str = param("", "channel label, unique in the montage (e.g. LT_L1_L)")
    muscle: str = param("", "muscle under the electrodes (e.g. longissimus thoracis, iliocostalis lumborum)")
    side: Literal["left", "right"] = param("left", "body side")
    level: str = param("", "vertebral level of the electrodes (e.g. L1, L3)")
    placement: str = param("", "placement text (SENIAM wording or the lab's)")

    def __post_init__(self) -> None:
        if not self.label or not all(c.isalnum() or c in "-_" for c in self.label):
            raise ConfigError(f"label must be a non-empty name of letters, digits, - or _, not {self.label!r}")
        if not self.muscle.strip():
            raise ConfigError(f"muscle of channel {self.label!r} is missing")
        if not _LEVEL.match(self.level):
            raise ConfigError(
                f"level of channel {self.label!r} must be a vertebra (C1-C7, T1-T12, L1-L5, S1-S5), not {self.level!r}"
            )


@dataclass(frozen=True)
class EmgConfig:
    """The surface-EMG montage (design/emg.md): one table per channel under ``[[emg.channels]]``."""

    channels: tuple[EmgChannel, ...] = param((), "the montage's channels")

    def __post_init__(self) -> None:
        labels = [c.label for c in self.channels]
        dup = sorted({x for x in labels if labels.count(x) > 1})
        if dup:
            raise ConfigError(f"emg.channels has duplicate label {dup[0]!r}: each channel needs its own label")

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(c.label for c in self.channels)


@dataclass(frozen=True)
class ProtocolBody:
    """The TOML file, key by key."""

    name: str = param("", "protocol name")
    description: str = param("", "free text")
    kind: ProtocolKind = param("trial", "trial: the drive assists; mvc: EMG reference efforts, drive never enabled")
    load_kg: float = param(15.0, "[P] Sec. VI: 15 kg", unit="kg", ge=0, le=100)
    timing: TimingConfig = field(default_factory=TimingConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    stream: StreamConfig = field(default_factory=StreamConfig)
    emg: EmgConfig = field(default_factory=EmgConfig)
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
        floor = self.controller.pid.min_tension_n
        if 0 < floor <= self.safety.slack_force_n:
            raise ConfigError(
                "controller.pid.min_tension_n must be above safety.slack_force_n (or 0): else the "
                "supervisor cannot tell a cable held at the minimum tension from a slack one"
            )
        check_reference_limits(self)
        if self.kind == "mvc":
            if not self.emg.channels:
                raise ConfigError('kind = "mvc" needs an [emg] montage: an MVC trial records the EMG reference')
            if self.controller.reference.kind != "impedance":
                raise ConfigError('kind = "mvc" takes no bench reference: the drive is never enabled')


def check_reference_limits(body: ProtocolBody) -> None:
    """A prescribed reference must stay inside the limits it will meet: at most
    ``safety.force_ref_limit_n`` (the clamp would distort it), at least the cable-slack guards
    (a cable cannot push: below them the loop stops paying cable out), and reached before the
    excitation starts (tare and ramp inside the lead-in)."""
    ref = body.controller.reference
    if ref.kind not in BENCH_KINDS:
        return
    high, low = ref.bias_n + ref.amplitude_n, ref.bias_n - ref.amplitude_n
    limit = body.safety.force_ref_limit_n
    if high > limit:
        raise ConfigError(
            f"controller.reference.amplitude_n: bias_n + amplitude_n = {high:g} N exceeds "
            f"safety.force_ref_limit_n = {limit:g} N"
        )
    pid = body.controller.pid
    guard = max(pid.slack_force_n, body.safety.slack_force_n, pid.min_tension_n)
    if low < guard:
        raise ConfigError(
            f"controller.reference.amplitude_n: bias_n - amplitude_n = {low:g} N is below the cable-slack "
            f"guard of {guard:g} N (controller.pid.slack_force_n, safety.slack_force_n, controller.pid.min_tension_n)"
        )
    t = body.timing
    if t.tare_s + t.ramp_s > t.lead_in_s:
        raise ConfigError(
            "timing.ramp_s: a bench reference needs the tare and the ramp inside the lead-in "
            f"(tare_s + ramp_s = {t.tare_s + t.ramp_s:g} s > lead_in_s = {t.lead_in_s:g} s)"
        )
    if ref.kind in ("chirp", "multisine"):
        nyquist = 0.5 * t.rate_hz
        if ref.f_stop_hz >= 0.5 * nyquist:
            raise ConfigError(
                f"controller.reference.f_stop_hz must be below a quarter of timing.rate_hz ({0.5 * nyquist:g} Hz)"
            )
        if ref.f_start_hz < 1.0 / t.cycle_s:
            raise ConfigError(
                f"controller.reference.f_start_hz must be at least 1 / (timing.flexion_s + timing.extension_s) "
                f"= {1.0 / t.cycle_s:.3g} Hz: one excitation lasts one cycle"
            )


def _standing_subjects(body: ProtocolBody, data: dict[str, Any], source: str) -> ProtocolBody:
    """A bench reference is prescribed with the wearer standing still, and an MVC trial's efforts
    move no joint (the simulated wearer stands still): every subject's motion
    becomes ``kind = "stand"``; one that asks for stoop cycles is refused."""
    from dataclasses import replace

    tables = data.get("subjects") or []
    for i, table in enumerate(tables):
        motion = table.get("motion") if isinstance(table, dict) else None
        if isinstance(motion, dict) and motion.get("kind", "stand") != "stand":
            why = (
                'kind = "mvc": the efforts are prone and isometric, the device never moves'
                if body.kind == "mvc"
                else f'controller.reference.kind = "{body.controller.reference.kind}"'
            )
            raise ConfigError(
                f'{source}: subjects[{i}].motion.kind must be "stand" with a bench reference or an MVC protocol '
                f"({why}): the wearer stands still."
            )
    subjects = tuple(replace(s, motion=replace(s.motion, kind="stand")) for s in body.subjects)
    return replace(body, subjects=subjects)


def protocol_body(data: dict[str, Any], source: str) -> ProtocolBody:
    """Validate a parsed protocol table (after any overrides) as :class:`ProtocolBody`.

    The plant tables (``[plant]`` and each subject's ``plant``) come back as they were written:
    their keys belong to the simulated plant (:mod:`exo_cli.plant.sim.params`) and are resolved
    where a protocol is loaded (:mod:`exo_cli.protocol.load`).
    """
    body = from_mapping(ProtocolBody, data, source=source)
    if body.controller.reference.kind in BENCH_KINDS or body.kind == "mvc":
        body = _standing_subjects(body, data, source)
    return body
