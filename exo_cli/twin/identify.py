"""Identify the plant from recorded trials alone (``design/digital-twin.md``).

Uses only ``/signals``, ``/tare``, the protocol and the controller settings (never ``/truth``,
never the plant values of ``config_json``). Two stages, both on the training cycles (the last
30 % of each file's complete cycles are held out):

1. direct regressions on what the signals show nearly directly, each repeated per cycle so that
   the spread over cycles gives the 95 % interval (t interval over the cycles):
   the load-cell filter and noise from the force's spectrum (in-trial above 200 Hz, where it is
   the noise, with the upright tare, where the filter's corner shows); the drive's velocity loop and the
   round-trip delay from velocity_ref -> motor_velocity (a delayed first-order lag); the
   transmission in each direction from current against force split by the sign of the motor
   velocity (capstan friction and gear losses act together: only the two branch slopes are
   told, the split assumes the driving efficiency nominal); and the series stiffness, the cable
   paid out per radian and the zero-stretch offset from motor position against force and trunk
   angle (pulley cable = offset + interface compression(F) + F / k_b - pay-out x theta). The
   drive (the round trip, its split between the command and the sensor side, the velocity
   loop) is then fitted on batched replays of the recorded commands (:func:`refine_drive`),
   around the regressions' plant and again around the refined one;
2. a simulation-based refinement (``scipy.optimize.least_squares``) of the parameters the
   replay is most sensitive to, every Jacobian evaluated as one batch of the simulated plant
   replaying the recorded motion (:func:`exo_cli.twin.replay.simulate`); its interval is the
   cluster-robust (cycles as clusters) covariance of the fit, with how far the values held
   nominal (``HELD``), each at either end of its range, move the fit.

The stages live in their own modules: :mod:`exo_cli.twin.regressions` (stage 1),
:mod:`exo_cli.twin.drive_fit` (the drive), :mod:`exo_cli.twin.refinement` (stage 2),
:mod:`exo_cli.twin.intervals` and :mod:`exo_cli.twin.assembly` (the plant file); this module
runs them in order (:func:`identify`) and keeps their names.

Every fit lets the simulated wearer follow the gyro-anchored trunk angle (:mod:`exo_cli.twin.motion`:
the IMU's fused angle has a slow dynamic error in the stoop's own band, which biased the fits);
the held-out cycles are then replayed on the twin and on the nominal plant with the same motion,
as every replay is (``design/digital-twin.md``, "Replay"), and the fit % of both is reported
("Fit").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from exo_cli.errors import TrialFileError
from exo_cli.twin import motion, screen
from exo_cli.twin.assembly import (
    _OPTIONAL_KEYS,
    _WITH,
    SCREENED,
    _ci,
    _drive_defaults,
    _motion_note,
    _report,
    _screen,
    params_of,
    plant_flat,
    true_lumped,
    true_named,
)
from exo_cli.twin.drive_fit import (
    _BOOTSTRAP,
    _ROUNDS,
    _SHARE_BOUNDS,
    _SHARE_GRID_S,
    _SIDE_DELAY_S,
    DRIVE_NUISANCE,
    DriveFit,
    drive_replay,
    refine_drive,
    share_bounds,
)
from exo_cli.twin.intervals import (
    HELD,
    NOMINAL,
    _cluster_robust,
    _interval,
    _t95,
)
from exo_cli.twin.plantfile import Fit, PlantFile, Source, nest
from exo_cli.twin.refinement import (
    _COULOMB_START,
    _DECIMATE,
    _HELD_NOTE,
    _LINEAR,
    _REF_SIGNALS,
    _REFINED_FLOOR,
    _WIDTH,
    NUISANCE,
    REFINE,
    Vector,
    _lp,
    _residual_parts,
    difference_columns,
    refine,
)
from exo_cli.twin.regressions import (
    _HELD_MAX,
    _LC_LSB_N,
    _NOISE_BAND,
    _ON_GRID_MIN,
    SERIES_AT_N,
    Direct,
    ForcePath,
    _lc_psd,
    _since_reversal,
    branch_told,
    force_path,
    held_fraction,
    load_cell_noise,
    on_step_grid,
    series_stiffness,
    split_transmission,
    stiffness,
    transmission,
    velocity_loop,
)
from exo_cli.twin.replay import (
    Recording,
    fits,
    load_recording,
    mean_plant,
    simulate,
)

#: the stages' names, as they were when this module held them all (tests, benchmarks, callers)
__all__ = [
    "DRIVE_NUISANCE",
    "HELD",
    "HOLD_OUT_FRACTION",
    "MIN_CYCLES",
    "NOMINAL",
    "NUISANCE",
    "REFINE",
    "SCREENED",
    "SERIES_AT_N",
    "_BOOTSTRAP",
    "_COULOMB_START",
    "_DECIMATE",
    "_HELD_MAX",
    "_HELD_NOTE",
    "_LC_LSB_N",
    "_LINEAR",
    "_NOISE_BAND",
    "_ON_GRID_MIN",
    "_OPTIONAL_KEYS",
    "_REFINED_FLOOR",
    "_REF_SIGNALS",
    "_ROUNDS",
    "_SHARE_BOUNDS",
    "_SHARE_GRID_S",
    "_SIDE_DELAY_S",
    "_WIDTH",
    "_WITH",
    "Direct",
    "DriveFit",
    "FileFit",
    "ForcePath",
    "Identified",
    "Split",
    "Vector",
    "_ci",
    "_cluster_robust",
    "_drive_defaults",
    "_interval",
    "_lc_psd",
    "_lp",
    "_motion_note",
    "_report",
    "_residual_parts",
    "_screen",
    "_since_reversal",
    "_t95",
    "branch_told",
    "difference_columns",
    "drive_replay",
    "force_path",
    "held_fraction",
    "identify",
    "load_cell_noise",
    "on_step_grid",
    "params_of",
    "plant_flat",
    "refine",
    "refine_drive",
    "series_stiffness",
    "share_bounds",
    "split_cycles",
    "split_transmission",
    "stiffness",
    "transmission",
    "true_lumped",
    "true_named",
    "velocity_loop",
]

MIN_CYCLES = 3  #: complete cycles a file needs: at least 2 to fit on, 1 to hold out
HOLD_OUT_FRACTION = 0.3


@dataclass
class Split:
    train: list[int]
    hold: list[int]


def split_cycles(rec: Recording) -> Split:
    """The training and held-out cycles of a file: the last 30 % of its complete cycles (at
    least one) are held out. Refuses, in one sentence, a trial too short to identify."""
    complete = rec.complete_cycles()
    # the first cycle carries the force ramp-in: it is a cycle like the others for the fit
    if len(complete) < MIN_CYCLES:
        if rec.status != "complete":
            raise TrialFileError(
                f"{rec.path}: the trial was aborted ({rec.abort_reason or 'safety stop'}) after "
                f"{len(complete)} complete cycle(s); at least {MIN_CYCLES} are needed to identify "
                "(fit on some, check on the rest): record a longer trial, or add this one to others "
                "of the same subject.",
                exit_code=2,
            )
        raise TrialFileError(
            f"{rec.path}: {len(complete)} complete cycle(s), too short to identify (at least "
            f"{MIN_CYCLES}: fit on some, check on the rest); record at least {MIN_CYCLES} cycles "
            "(`exo run-trial --cycles 10`).",
            exit_code=2,
        )
    n_hold = max(1, int(round(HOLD_OUT_FRACTION * len(complete))))
    return Split(train=complete[:-n_hold], hold=complete[-n_hold:])


# --- the whole identification --------------------------------------------------------------------
@dataclass
class FileFit:
    """One source file's held-out cycles and their fit % with the twin and the nominal plant."""

    path: str
    hold: list[int]
    twin: dict[str, float]
    nominal: dict[str, float]
    #: where the supervisor stopped each replay ("" when it ran to the end)
    stops: dict[str, str] = field(default_factory=dict)


@dataclass
class Identified:
    plant_file: PlantFile
    per_file_fit: list[FileFit]
    evaluations: int
    lumped_values: dict[str, float]
    #: the estimates not identified (``twin.screen``) and what the plant file keeps instead
    rejected: dict[str, screen.Rejected] = field(default_factory=dict)


def _check_sources(recs: Sequence[Recording]) -> None:
    """One subject's files, each once (a file given twice would count its cycles twice, and
    narrow every interval for nothing)."""
    seen: dict[str, Recording] = {}
    for r in recs:
        if r.sha256 in seen:
            raise TrialFileError(
                f"{r.path}: the same recording as {seen[r.sha256].path} (sha256 {r.sha256[:12]}...); give each "
                "trial once.",
                exit_code=2,
            )
        seen[r.sha256] = r
    ids = {r.subject.id for r in recs}
    if len(ids) > 1:
        raise TrialFileError(
            f"{recs[0].path}: the files are of different subjects ({', '.join(sorted(ids))}); a twin is "
            "one subject's: identify each subject's files separately.",
            exit_code=2,
        )


def identify(
    paths: Sequence[str | Path], *, refine_nfev: int = 6, progress: Callable[[str], None] | None = None
) -> Identified:
    """Identify one subject's plant from its trial files (see the module docstring)."""
    from exo_cli import __version__
    from exo_cli.run.session import now_utc

    say = progress or (lambda _m: None)
    measured = [load_recording(p) for p in paths]
    _check_sources(measured)
    splits = [split_cycles(r) for r in measured]
    # every fit below, and the held-out fit, lets the simulated wearer follow the gyro-anchored
    # angle (twin.motion) where the file has a usable rate, as design/digital-twin.md's replay does
    motions = [motion.of_recording(r) for r in measured]
    recs = [replace(r, wearer_angle_rad=m.angle_rad) if m.used else r for r, m in zip(measured, motions, strict=True)]
    for r, m in zip(measured, motions, strict=True):
        if not m.used:
            say(f"{r.path.name}: the wearer follows the measured angle ({m.reason})")
    closed = [i for i, r in enumerate(recs) if r.protocol.body.controller.mode == "closed-loop"]
    imu_latency = NOMINAL.imu.latency_s
    drive_evals = 0
    est: dict[str, float] = {}
    ci: dict[str, tuple[float, float]] = {}
    method: dict[str, str] = {}

    # velocity loop and delay (closed loop only: open loop sends no velocity reference)
    say("drive: velocity loop and round-trip delay")
    if closed:
        vals = [velocity_loop(recs[i], splits[i].train) for i in closed]
        for j, key in enumerate(("round_trip_delay_s", "velocity_bandwidth_hz")):
            est[key] = float(np.mean([v[j] for v in vals]))
            per_cycle: list[float] = [x for v in vals for x in (v[2] if j == 0 else v[3])]
            lo_, hi_ = _interval(est[key], per_cycle)
            # the resolution of the fit's model (the drive's 20 kHz PI and its transport seen
            # at 1 kHz): on simulated recordings the delay is within a quarter tick, the bandwidth
            # within 10 %; the interval is never narrower
            floor = {"round_trip_delay_s": 0.25 / recs[0].rate_hz, "velocity_bandwidth_hz": 0.10 * est[key]}[key]
            ci[key] = (min(lo_, est[key] - floor), max(hi_, est[key] + floor))
            method[key] = (
                "velocity_ref -> motor_velocity: the drive's PI loop on the rotor inertia, delayed (least squares)"
            )
    else:
        est["round_trip_delay_s"] = NOMINAL.drive.can_delay_s + NOMINAL.drive.sensor_delay_s
        est["velocity_bandwidth_hz"] = NOMINAL.drive.velocity_bandwidth_hz
        for key in ("round_trip_delay_s", "velocity_bandwidth_hz"):
            method[key] = (
                "nominal: open-loop trials send no velocity reference (the drive runs its current loop, and a "
                "stoop's smooth current command does not show a few ms of delay)"
            )

    # load cell from the tares (pooled over files: mean of the estimates)
    say("load cell: filter and noise from the force's spectrum (training cycles and upright tare)")
    lc = [load_cell_noise(r, sp.train) for r, sp in zip(recs, splits, strict=True)]
    lc_notes = sorted({force_path(r, sp.train).note for r, sp in zip(recs, splits, strict=True)})
    lc = [x for x in lc if np.isfinite(x[0])]
    if lc:
        arr = np.array(lc)
        est["lowpass_hz"], est["noise_rms_n"] = float(arr[:, 0].mean()), float(arr[:, 3].mean())
        ci["lowpass_hz"] = (float(arr[:, 1].min()), float(arr[:, 2].max()))
        ci["noise_rms_n"] = (float(arr[:, 4].min()), float(arr[:, 5].max()))
        joint = (
            "Whittle fit of the force's spectrum: in-trial above 200 Hz (the noise level and the transport) "
            "with the upright tare (the filter's corner); interval from Whittle's Fisher information"
        )
        notes = [n if n.startswith("Whittle") else f"{joint} ({n})" if n else joint for n in lc_notes]
        method["lowpass_hz"] = method["noise_rms_n"] = "; ".join(notes)
    else:
        est["lowpass_hz"], est["noise_rms_n"] = NOMINAL.load_cell.lowpass_hz, NOMINAL.load_cell.noise_rms_n
    # what the rig file states about its amplifier (the first file that states it) stands in for
    # a value the spectrum does not tell; screened now: the regressions below use the filter
    stated: dict[str, float] = {}
    for r in measured:
        for k, v in screen.stated_load_cell(r.attrs).items():
            stated.setdefault(k, v)
    rejected: dict[str, screen.Rejected] = {}
    _screen(est, ci, method, rejected, ("lowpass_hz", "noise_rms_n"), stated)

    say("transmission per direction: current against force")
    tx = [transmission(r, sp.train, est["lowpass_hz"]) for r, sp in zip(recs, splits, strict=True)]
    nominal = _drive_defaults()
    both_told = True
    for k in ("s_in", "s_out"):
        pooled, per_cycle = [t[0][k] for t in tx], [x for t in tx for x in t[1][k]]
        if branch_told(pooled, per_cycle):
            est[k] = float(np.mean(pooled))  # branch_told: every file's slope finite and positive
            ci[k] = _interval(est[k], per_cycle)
            method[k] = "current against force per direction of motion (regression)"
        else:
            est[k] = nominal[k]
            both_told = False
            method[k] = (
                "too little steady motion this way for the regression (an open-loop trial's motor barely turns "
                "while it pays out): nominal"
            )
    coulombs = [t[0]["coulomb"] for t in tx if math.isfinite(t[0]["coulomb"])]
    est["coulomb"] = float(np.mean(coulombs)) if coulombs and both_told else nominal["coulomb"]

    say("series stiffness, pay-out and slack: motor position against force and trunk angle")
    mu_theta = split_transmission(est["s_in"], est["s_out"])[0]
    st = [stiffness(r, sp.train, est["lowpass_hz"], imu_latency, mu_theta) for r, sp in zip(recs, splits, strict=True)]
    for k in st[0][0]:
        est[k] = float(np.mean([s[0][k] for s in st]))
        ci[k] = _interval(est[k], [x for s in st for x in s[1][k]])
        method[k] = "motor position against force and trunk angle (nonlinear regression)"
    est["damping_n_s_per_m"] = NOMINAL.interface.damping_n_s_per_m
    # the friction state's slip distance between the two branches (plant.md: delta 0.5-3 mm):
    # how fast the current changes branch at a reversal; only the simulation sees it
    est["slip_m"] = NOMINAL.cable.slip_distance_m

    def fit_drive(nuisance: Mapping[str, tuple[float, float]] | None = None) -> int:
        """:func:`refine_drive` around the plant ``est`` holds now; ``est`` and ``ci`` take its
        delay and bandwidth. Returns its batch evaluations."""
        fit = refine_drive(
            [recs[i] for i in closed],
            [splits[i].train for i in closed],
            {**_drive_defaults(), **est},
            nuisance=nuisance,
        )
        d, bw = fit.delay_s, fit.bandwidth_hz
        est["round_trip_delay_s"], est["velocity_bandwidth_hz"], est["command_share"] = d, bw, fit.command_share
        # the statistical interval of a nearly deterministic fit is far narrower than what the
        # fixed parts of the drive's replay (its load, the transport seen at 1 kHz) allow: it is
        # never narrower than a tenth of a tick and 5 % of the bandwidth (the spread of this fit
        # on simulated recordings of plants drawn across design/plant.md's ranges)
        floor_d, floor_b = 0.1 / recs[0].rate_hz, 0.05 * bw
        dci, bci = fit.delay_ci, fit.bandwidth_ci
        ci["round_trip_delay_s"] = (min(dci[0], d - floor_d), max(dci[1], d + floor_d))
        ci["velocity_bandwidth_hz"] = (min(bci[0], bw - floor_b), max(bci[1], bw + floor_b))
        ci["command_share"] = fit.share_ci
        return fit.evaluations

    if closed and refine_nfev > 0:
        say("drive: refining the velocity loop on batched replays of the recorded commands")
        drive_evals = fit_drive()  # the regressions' plant around the drive
        for key in ("round_trip_delay_s", "velocity_bandwidth_hz"):
            method[key] = (
                "least squares on batched simulated drives fed the recorded commands (high-passed motor "
                "velocity; started from the velocity_ref -> motor_velocity regression); cluster-robust interval"
            )
        method["command_share"] = (
            "the round trip split by a grid of batched simulated drives fed the recorded commands (high-passed "
            "motor velocity and current), each side within design/plant.md's 1-2 ms; interval from a bootstrap "
            "over the training cycles"
        )
    evaluations = drive_evals
    if refine_nfev > 0:
        say("refining in simulation (batched replays, scipy least_squares)")
        use = list(zip(recs, splits, strict=True))  # closed and open loop alike: a replay is either
        c0_before = est["c0_m"]
        est.setdefault("cable_stiffness_n_per_m", NOMINAL.cable.stiffness_n_per_m)
        est["coulomb"] = min(max(est["coulomb"], _COULOMB_START[0]), _COULOMB_START[1])
        alternatives = [
            {"coulomb": nominal["coulomb"]},
            {"c0_m": nominal["c0_m"]},
            {"coulomb": nominal["coulomb"], "c0_m": nominal["c0_m"]},
        ]
        values, rci, n_ev = refine(
            [u[0] for u in use], [u[1] for u in use], est, max_nfev=refine_nfev, alternatives=alternatives
        )
        evaluations += n_ev
        # slack = c0 - the pulley's first position: it moves with the refined offset
        est["slack_m"] += values["c0_m"] - c0_before
        ci["slack_m"] = (
            est["slack_m"] - (values["c0_m"] - rci["c0_m"][0]),
            est["slack_m"] + (rci["c0_m"][1] - values["c0_m"]),
        )
        method["slack_m"] = "the refined zero-stretch offset against the pulley's first recorded position"
        for k in values:
            est[k] = values[k]
            ci[k] = rci[k]
            method[k] = (
                (method.get(k, "") + "; " if k in method else "")
                + "simulation least squares (cluster-robust, with "
                + _HELD_NOTE
                + ")"
            )
            if k in ("damping_n_s_per_m", "slip_m"):
                method[k] = "simulation least squares on the training cycles (cluster-robust, with " + _HELD_NOTE + ")"
        for f_ in SERIES_AT_N:
            method[f"series_stiffness_{int(f_)}n"] = (
                "from the refined interface and cable stiffness (delta method, with " + _HELD_NOTE + ")"
            )

    if closed and refine_nfev > 0:
        # the drive again, now around the refined plant: its first fit held the rest at the
        # regressions' values, whose errors it absorbed (delay and bandwidth trade off)
        say("drive: refining the velocity loop again around the refined plant")
        evaluations += fit_drive(DRIVE_NUISANCE)
        for key in ("round_trip_delay_s", "velocity_bandwidth_hz"):
            method[key] += (
                "; refit around the refined plant, the interval with the current loop's and the viscous "
                "friction's spread (held nominal)"
            )
        method["command_share"] += "; refit around the refined plant"

    _screen(est, ci, method, rejected, tuple(k for k in SCREENED if k not in rejected), stated)
    twin = params_of(est)
    say("replaying the held-out cycles on the twin and on the nominal plant")
    per_file_fit = []
    for r, sp in zip(recs, splits, strict=True):
        sims = simulate(r, [mean_plant(twin), mean_plant(NOMINAL)])
        twin_f, nominal_f = (fits(r.signals, sm.signals, sp.hold) for sm in sims)
        stops = {"twin": sims[0].stop_reason, "nominal": sims[1].stop_reason}
        per_file_fit.append(FileFit(str(r.path), list(sp.hold), twin_f, nominal_f, stops))
    twin_fit = {k: float(np.mean([f.twin[k] for f in per_file_fit])) for k in per_file_fit[0].twin}
    nominal_fit = {k: float(np.mean([f.nominal[k] for f in per_file_fit])) for k in per_file_fit[0].nominal}

    flat = plant_flat(est)
    parameters, lumped = _report(est, ci, method, flat)
    pf = PlantFile(
        plant=nest(flat),
        parameters=parameters,
        lumped=lumped,
        fit=Fit(cycles=tuple(splits[0].hold), twin=twin_fit, nominal=nominal_fit),
        sources=tuple(Source(r.path.name, r.sha256, tuple(sp.train)) for r, sp in zip(recs, splits, strict=True)),
        software_version=__version__,
        created_utc=now_utc(),
        notes=(
            "Identified by exo identify from /signals, /tare and the protocol only. Fit % on the held-out "
            "cycles (fit.cycles of each source: the cycles not in cycles_used). A replay is the twin's mean "
            "prediction (the per-cycle spread of the sheath bend, the load-cell noise and the current noise set to "
            "zero). " + _motion_note(measured, motions)
        ),
    )
    return Identified(pf, per_file_fit, evaluations, est, rejected)
