"""Replay a recorded trial on a plant (``design/digital-twin.md``, "Replay" and "Fit").

The recorded trunk angle drives the simulated wearer (the measured angle, advanced by the IMU
latency, stands in for the true one), the IMU reports exactly what was recorded, and the file's
own protocol and controller run as recorded (or another protocol's controller). Many candidate
plants replay the same recording as one batch (:func:`simulate`): identification uses it to
evaluate a whole population at once.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.config import from_mapping, to_dict
from exo_cli.errors import ConfigError, ExoError, TrialFileError
from exo_cli.plant.sim import kernel as K
from exo_cli.plant.sim.params import SimParams
from exo_cli.protocol.load import Protocol, protocol_from_table
from exo_cli.protocol.schema import ControllerConfig, Subject
from exo_cli.trial.reader import Trial

#: the signals the fit is reported for, and how each is computed from ``/signals``
FIT_SIGNALS = ("motor_current", "motor_velocity", "tracking_error", "force")


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class Recording:
    """What a replay and identification may use of a trial file (never ``/truth``, never the plant
    values of ``config_json``): its signals, tare, protocol and controller settings."""

    path: Path
    sha256: str
    protocol: Protocol  #: the trial's protocol as it ran, its [plant] tables emptied
    subject: Subject
    signals: dict[str, np.ndarray]
    tare_angle_rad: float
    tare_ticks: int
    status: str
    abort_reason: str
    attrs: dict[str, Any]
    #: the tare-corrected angle the simulated wearer follows; None: the measured angle, as
    #: design/digital-twin.md's replay has it. Identification sets it (``twin.motion``).
    wearer_angle_rad: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.signals["time"].shape[0])

    @property
    def rate_hz(self) -> float:
        return float(self.protocol.body.timing.rate_hz)

    def complete_cycles(self) -> list[int]:
        """Cycles recorded whole (the last one of an aborted trial is not)."""
        return complete_cycles(self.signals["cycle"], self.status)


def complete_cycles(cycle: np.ndarray, status: str) -> list[int]:
    """The cycles of a ``/signals/cycle`` column recorded whole: all of a complete trial's; of an
    aborted one, those the recording went on past."""
    cyc = np.asarray(cycle)
    present = sorted(int(c) for c in np.unique(cyc) if c >= 0)
    if status == "complete" or not present:
        return present
    last = int(cyc[-1])
    return [c for c in present if c < last or (last < 0 and c < present[-1])]


def _strip_plant(body: dict[str, Any]) -> dict[str, Any]:
    """The protocol body without any plant value (on a simulated file they are the answer)."""
    out: dict[str, Any] = json.loads(json.dumps(body))
    out["plant"] = {}
    for s in out.get("subjects", []):
        s["plant"] = {}
    imp = out.get("controller", {}).get("impedance", {})
    # config_json holds the impedance in its force form (eq. 14) beside the torque form it came
    # from: keep the force form only
    for k in ("stiffness_nm", "damping_nm_s_per_rad", "inertia_nm_s2_per_rad"):
        imp[k] = None
    return out


def recording_from_trial(trial: Trial, sha256: str = "") -> Recording:
    """The usable part of a loaded trial; one sentence for what is missing."""
    path = trial.path
    sig = trial.signals
    if "motor_position" not in sig or not np.isfinite(sig["motor_position"]).any():
        raise TrialFileError(
            f"{path}: /signals/motor_position is missing (the file was written before it was added); "
            "it cannot be identified or replayed, but `exo analyze` still reads it.",
            exit_code=2,
        )
    try:
        cfg = trial.config
    except (ValueError, KeyError):
        raise TrialFileError(f"{path}: root attribute config_json is not valid JSON.", exit_code=2) from None
    if "protocol" in cfg and "subject" in cfg:
        body = _strip_plant(cfg["protocol"])
        subject_table = dict(cfg["subject"])
    else:
        try:
            body = tomllib.loads(str(trial.attrs["protocol_toml"]))
        except tomllib.TOMLDecodeError:
            raise TrialFileError(f"{path}: root attribute protocol_toml is not valid TOML.", exit_code=2) from None
        body = _strip_plant(body)
        sid = str(trial.attrs["subject"])
        subject_table = next((s for s in body.get("subjects", []) if s.get("id") == sid), {"id": sid})
    subject_table["plant"] = {}
    body["subjects"] = [subject_table]
    body.setdefault("timing", {})["cycles"] = int(trial.attrs.get("cycles", body["timing"].get("cycles", 10)))
    body.setdefault("controller", {})["mode"] = str(trial.attrs["control_mode"])
    try:
        protocol = protocol_from_table(body, str(trial.attrs["protocol_toml"]), Path(str(trial.attrs["protocol_path"])))
    except ConfigError as err:
        raise TrialFileError(f"{path}: its recorded protocol cannot be used ({err})", exit_code=2) from None
    subject = protocol.subjects[0]
    rate = float(trial.attrs["rate_hz"])
    tare = trial.groups.get("tare", {})
    status = str(trial.attrs["status"])
    return Recording(
        path=path,
        sha256=sha256,
        protocol=protocol,
        subject=subject,
        signals=_finite_signals(path, {k: np.asarray(v) for k, v in sig.items()}, status),
        tare_angle_rad=float(tare.get("trunk_angle_zero_rad", 0.0)),
        tare_ticks=int(round(float(protocol.body.timing.tare_s) * rate)),
        status=status,
        abort_reason=str(trial.attrs.get("abort_reason", "")),
        attrs=dict(trial.attrs),
    )


def _finite_signals(path: Path, sig: dict[str, np.ndarray], status: str) -> dict[str, np.ndarray]:
    """The signals, checked: a non-finite sample (a sensor's dropout, a broken logger) before the
    end of the last complete cycle is refused in one sentence, since identification fits every
    sample of those cycles and a replay is driven by them; after it (the tail of a trial stopped
    by the dropout) it is held at the last finite value, with a warning, so that the filters
    over the whole recording stay finite. Neither fit nor replay fit uses that tail."""
    import warnings

    from exo_cli.trial.reader import TrialFileWarning

    cyc = np.asarray(sig["cycle"])
    complete = complete_cycles(cyc, status)
    end = int(np.flatnonzero(cyc == complete[-1])[-1]) + 1 if complete else 0
    out = dict(sig)
    for name, x in sig.items():
        if x.dtype.kind != "f":
            continue
        bad = ~np.isfinite(x)
        if not bad.any():
            continue
        first = int(np.argmax(bad))
        if first < end:
            t = float(sig["time"][first]) if "time" in sig and np.isfinite(sig["time"][first]) else float("nan")
            raise TrialFileError(
                f"{path}: /signals/{name} has {int(bad[:end].sum())} non-finite sample(s) within its complete "
                f"cycles (the first at sample {first}, t = {t:.3f} s); it cannot be identified or replayed, but "
                "`exo analyze` still reads it.",
                exit_code=2,
            )
        if first == 0:  # nothing finite to hold (a file with no complete cycle)
            out[name] = np.zeros_like(x)
        else:
            idx = np.where(bad, 0, np.arange(x.size))
            np.maximum.accumulate(idx, out=idx)
            out[name] = x[idx]
        warnings.warn(
            f"{path}: /signals/{name} has {int(bad.sum())} non-finite sample(s) after its last complete cycle "
            f"(from t = {float(sig['time'][first]):.3f} s); held at the last finite value there, which neither "
            "the fit nor the replay's fit uses.",
            TrialFileWarning,
            stacklevel=3,
        )
    return out


def load_recording(path: str | Path) -> Recording:
    """Load a trial file for identification or replay (its ``/truth`` is not read)."""
    from exo_cli.trial.reader import load_trial

    trial = load_trial(path, truth=False)
    return recording_from_trial(trial, file_sha256(path))


GYRO_ANCHORED = "gyro-anchored"  #: the replay attribute ``replay_motion`` when the rate was used


def wearer_motion(rec: Recording) -> tuple[Recording, str]:
    """``rec`` with the wearer's angle a replay follows (``design/digital-twin.md``, Replay): the
    gyro's rate integrated over each cycle and anchored to the fused angle at the upright cycle
    boundaries (:mod:`exo_cli.twin.motion`) where the file has a usable rate, otherwise the
    measured angle; and which it is, in words (the replay's ``replay_motion`` attribute)."""
    from exo_cli.twin import motion

    if rec.wearer_angle_rad is not None:
        return rec, GYRO_ANCHORED
    m = motion.of_recording(rec)
    if m.used:
        return replace(rec, wearer_angle_rad=m.angle_rad), GYRO_ANCHORED
    return rec, f"measured angle ({m.reason})"


SMOOTH_HZ = 15.0  #: low-pass of the recorded angle before it drives the simulated wearer


def _zero_phase_lowpass(x: np.ndarray, cutoff_per_sample: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    if x.size < 30:
        return x.copy()
    sos = butter(2, 2.0 * cutoff_per_sample, output="sos")
    return np.asarray(sosfiltfilt(sos, x))


def corrected_angle(rec: Recording) -> np.ndarray:
    """The measured trunk angle from the upright zero throughout (during the tare the file holds
    the raw angle, after it the tare-corrected one)."""
    corrected = np.asarray(rec.signals["trunk_angle"], dtype=np.float64).copy()
    corrected[: rec.tare_ticks] -= rec.tare_angle_rad
    return corrected


def motion_table(rec: Recording, imu_latency_s: float, imu_rate_hz: float = 500.0) -> np.ndarray:
    """The recorded-motion table of the simulated plant (``kernel.R_*``): the true angle is the
    tare-corrected measured angle (or ``rec.wearer_angle_rad``) ``imu_latency_s`` later; the IMU
    columns are as recorded (raw, i.e. with the tare zero, so that the replay's own tare finds
    the same zero)."""
    s = rec.signals
    n = rec.n
    angle = np.asarray(s["trunk_angle"], dtype=np.float64)
    k = np.arange(n)
    corrected = corrected_angle(rec) if rec.wearer_angle_rad is None else np.asarray(rec.wearer_angle_rad)
    raw = angle.copy()
    raw[rec.tare_ticks :] += rec.tare_angle_rad
    table = np.zeros((n + 1, K.N_REC))
    # the IMU holds each frame (half a frame period of lag on average) and adds noise: a zero-phase
    # low-pass well above the motion's band (a stoop moves below 3 Hz) turns its staircase back
    # into a smooth motion, so that the simulated cable does not slide in 2 ms jerks
    smooth = _zero_phase_lowpass(corrected, SMOOTH_HZ / rec.rate_hz)
    shift = (imu_latency_s + 0.5 / imu_rate_hz) * rec.rate_hz
    ks = np.minimum(np.arange(n + 1) + shift, n - 1)
    table[:, K.R_TRUE] = np.interp(ks, k, smooth)
    table[:n, K.R_ANGLE] = raw
    table[:n, K.R_RATE] = s["trunk_velocity"]
    table[:n, K.R_ACC] = s["trunk_acceleration"]
    table[n, 1:4] = table[n - 1, 1:4]
    cyc = np.asarray(s["cycle"], dtype=np.float64)
    table[:n, K.R_CYCLE] = cyc
    table[n, K.R_CYCLE] = cyc[-1]
    return table


@dataclass
class Simulated:
    """One candidate's replay: its ``/signals`` rows and where the supervisor stopped it."""

    signals: dict[str, np.ndarray]
    truth: dict[str, np.ndarray] | None
    stop_reason: str
    tare_angle_rad: float
    tare_force_n: float


def replay_protocol(rec: Recording, other: Protocol | None) -> Protocol:
    """The recording's protocol, with ``other``'s controller (gains, mode) when given."""
    if other is None:
        return rec.protocol
    body = replace(rec.protocol.body, controller=other.body.controller)
    return replace(rec.protocol, body=body)


def simulate(
    rec: Recording,
    params: Sequence[SimParams],
    *,
    controller: ControllerConfig | None = None,
    n_ticks: int | None = None,
    seed: int = 0,
    truth: bool = False,
    controllers: Sequence[ControllerConfig] | None = None,
) -> list[Simulated]:
    """Replay ``rec`` on every plant of ``params`` as one batch (each its own element, the same
    recorded motion), for ``n_ticks`` ticks (default: as many as were recorded); every element
    runs ``controller`` (default: the recording's), or its own of ``controllers``."""
    from exo_cli.control.controller import Controller
    from exo_cli.plant.sim.plant import SimElement, SimPlant
    from exo_cli.run.loop import ControlLoop, warm_up
    from exo_cli.safety import supervisor as sup
    from exo_cli.trial.schema import SIGNAL_NAMES, TRUTH_NAMES
    from exo_cli.trial.writer import SampleBuffer

    body = rec.protocol.body
    ctrl = controller or body.controller
    timing = body.timing
    n = min(rec.n, timing.n_ticks) if n_ticks is None else min(n_ticks, rec.n, timing.n_ticks)
    warm_up()
    elements = [SimElement(p, rec.subject.motion, seed, 0) for p in params]
    tables = np.stack([motion_table(rec, p.imu.latency_s, p.imu.rate_hz) for p in params])
    plant = SimPlant(elements, timing, recorded=tables)
    batch = len(params)
    ctrls = list(controllers) if controllers is not None else [ctrl] * batch
    if len(ctrls) != batch:
        raise ValueError(f"{len(ctrls)} controllers for {batch} plants")
    controller_ = Controller(ctrls, [body.safety] * batch, timing.rate_hz)
    supervisor = sup.Supervisor([body.safety] * batch, timing.rate_hz, [c.transmission for c in ctrls])
    groups = ["signals", "truth"] if truth else ["signals"]
    buffer = SampleBuffer.allocate(batch, n, groups)
    loop = ControlLoop(plant, controller_, supervisor, timing, buffer, stop_hold_s=body.safety.stop_hold_s)
    result = loop.run()
    out = []
    for b in range(batch):
        rows = buffer.rows(b, 0, int(result.rows[b]))
        sig = {name: rows["signals"][name] for name in SIGNAL_NAMES}
        tr = {name: rows["truth"][name] for name in TRUTH_NAMES} if truth else None
        stop = result.stops[b]
        out.append(
            Simulated(
                signals=sig,
                truth=tr,
                stop_reason="" if stop is None else stop.reason,
                tare_angle_rad=float(result.tare_angle_rad[b]),
                tare_force_n=float(result.tare_force_n[b]),
            )
        )
    return out


# --- fit -----------------------------------------------------------------------------------------
def signal_of(signals: Mapping[str, np.ndarray], name: str) -> np.ndarray:
    if name == "tracking_error":
        return np.asarray(signals["force"], dtype=np.float64) - np.asarray(signals["force_ref"], dtype=np.float64)
    return np.asarray(signals[name], dtype=np.float64)


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """100 (1 - ||y - y_hat|| / ||y - mean y||): MATLAB ``compare``'s normalised fit."""
    den = float(np.linalg.norm(y - np.mean(y)))
    if den == 0.0 or y.size == 0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - y_hat)) / den)


def cycle_mask(cycle: np.ndarray, cycles: Sequence[int]) -> np.ndarray:
    return np.isin(cycle, np.asarray(list(cycles), dtype=np.int64)) & (cycle >= 0)


def fits(
    recorded: Mapping[str, np.ndarray], replayed: Mapping[str, np.ndarray], cycles: Sequence[int]
) -> dict[str, float]:
    """Fit % per signal over the in-cycle samples of ``cycles`` (a replay shorter than the
    recording, stopped by the supervisor, counts its missing samples as zero)."""
    n = len(recorded["time"])
    mask = cycle_mask(np.asarray(recorded["cycle"]), cycles)
    out = {}
    for name in FIT_SIGNALS:
        y = signal_of(recorded, name)
        y_hat = np.zeros(n)
        r = signal_of(replayed, name)
        y_hat[: min(n, r.size)] = r[:n]
        out[name] = fit_percent(y[mask], y_hat[mask])
    return out


def rmse_tracking(signals: Mapping[str, np.ndarray], cycles: Sequence[int]) -> float:
    mask = cycle_mask(np.asarray(signals["cycle"]), cycles)
    e = signal_of(signals, "tracking_error")[mask]
    return float(math.sqrt(np.mean(e**2))) if e.size else float("nan")


# --- the replay command --------------------------------------------------------------------------
@dataclass
class ReplayResult:
    path: Path
    cycles: list[int]
    twin: dict[str, float]
    nominal: dict[str, float]
    rmse_recorded_n: float
    rmse_twin_n: float
    rmse_nominal_n: float
    stop_reason: str
    recorded: dict[str, np.ndarray]
    replayed: dict[str, np.ndarray]
    replayed_nominal: dict[str, np.ndarray]
    nominal_stop_reason: str = ""
    #: the wearer's motion the replay followed (:func:`wearer_motion`)
    motion: str = GYRO_ANCHORED


def replay_filename(rec: Recording) -> str:
    return f"{rec.path.stem}_replay.h5"


def replay_trial(
    trial_path: str | Path,
    plant_path: str | Path,
    out_dir: str | Path,
    *,
    protocol_path: str | Path | None = None,
    force: bool = False,
    seed: int = 0,
) -> ReplayResult:
    """``exo replay``: simulate the recorded trial on the plant file (and on the nominal plant,
    for comparison), write the replay as an ``exo-trial/1`` file, and report the fit on the
    cycles the plant file did not use (all complete cycles when it used none of this file's)."""
    from exo_cli import __version__
    from exo_cli.errors import OutputExistsError
    from exo_cli.protocol.load import load_protocol
    from exo_cli.run.session import now_utc
    from exo_cli.trial.schema import STATUS_ABORTED, STATUS_COMPLETE
    from exo_cli.trial.writer import AS_WRITTEN, TrialWriter
    from exo_cli.twin.plantfile import load_plant_file

    pf = load_plant_file(plant_path)
    rec, motion_used = wearer_motion(load_recording(trial_path))
    params = pf.sim_params(str(plant_path))
    other = load_protocol(protocol_path) if protocol_path is not None else None
    out = Path(out_dir) / replay_filename(rec)
    if out.exists() and not force:
        raise OutputExistsError(f"{out}: exists; not overwritten (pass --force to replace it).")
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ExoError(f"{out_dir}: cannot create the output folder ({err.strerror}).") from None
    ctrl = other.body.controller if other is not None else None
    twin_run, nominal_run = simulate(
        rec, [mean_plant(params), mean_plant(SimParams())], controller=ctrl, seed=seed, truth=True
    )
    used = next((list(s.cycles_used) for s in pf.sources if s.sha256 == rec.sha256), [])
    cycles = [c for c in rec.complete_cycles() if c not in used] or rec.complete_cycles()
    attrs = dict(rec.attrs)
    protocol = replay_protocol(rec, other)
    body = to_dict(protocol.body)
    attrs.update(
        plant="sim",
        created_utc=now_utc(),
        software_version=__version__,
        control_mode=protocol.body.controller.mode,
        config_json=json.dumps(
            {
                "protocol": body,
                "subject": to_dict(rec.subject),
                "plant": {"params": to_dict(params), "plant_file": str(plant_path)},
                "seed": seed,
                "replay_of": {"path": rec.path.name, "sha256": rec.sha256},
            },
            sort_keys=True,
            default=str,
        ),
        replay_of=f"{rec.path.name} sha256:{rec.sha256}",
        replay_motion=motion_used,
        seed=seed,
    )
    attrs.pop("status", None)
    attrs.pop("abort_reason", None)
    status = STATUS_COMPLETE if not twin_run.stop_reason else STATUS_ABORTED
    w = TrialWriter(out, attrs, truth=True, timing=False, overwrite=force, storage=AS_WRITTEN)
    try:
        w.append({"signals": twin_run.signals, "truth": twin_run.truth or {}})
        w.set_group_attrs(
            "tare",
            {
                "trunk_angle_zero_rad": twin_run.tare_angle_rad,
                "force_offset_n": twin_run.tare_force_n,
                "duration_s": float(protocol.body.timing.tare_s),
                "description": "upright tare of the replay",
            },
        )
    except BaseException:
        w.abandon()
        raise
    w.close(status, twin_run.stop_reason)
    return ReplayResult(
        path=out,
        cycles=cycles,
        twin=fits(rec.signals, twin_run.signals, cycles),
        nominal=fits(rec.signals, nominal_run.signals, cycles),
        rmse_recorded_n=rmse_tracking(rec.signals, cycles),
        rmse_twin_n=rmse_tracking(twin_run.signals, cycles) if not twin_run.stop_reason else float("nan"),
        rmse_nominal_n=rmse_tracking(nominal_run.signals, cycles) if not nominal_run.stop_reason else float("nan"),
        stop_reason=twin_run.stop_reason,
        recorded=rec.signals,
        replayed=twin_run.signals,
        replayed_nominal=nominal_run.signals,
        nominal_stop_reason=nominal_run.stop_reason,
        motion=motion_used,
    )


def mean_plant(params: SimParams) -> SimParams:
    """The plant replayed: the per-cycle spread of the sheath bend, the load-cell noise and the
    drive's current noise (all random, none recorded) are set to zero, so that a replay is the
    twin's mean prediction rather than one more draw of its randomness (a draw adds its own
    variance to every difference from the recording: ``benchmarks/ceiling_sources.py``)."""
    return replace(
        params,
        cable=replace(params.cable, sheath_bend_cycle_variation=0.0),
        load_cell=replace(params.load_cell, noise_rms_n=0.0),
        drive=replace(params.drive, current_noise_a=0.0),
    )


def params_from_flat(flat: Mapping[str, Any], base: Mapping[str, Any] | None = None, source: str = "twin") -> SimParams:
    """SimParams from dotted keys over ``base`` (a nested [plant] table)."""
    from exo_cli.config import merge
    from exo_cli.twin.plantfile import nest

    return from_mapping(SimParams, merge(dict(base or {}), nest(flat)), source=source, where="plant")
