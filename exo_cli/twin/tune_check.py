"""Tuning checked before it is written (``design/digital-twin.md``, "Tuning on a twin").

The recorded trial is replayed on the twin with the protocol's gains and with the new ones, at
the twin's estimate and at the ends of its intervals (the series stiffness's low and high end,
as the margins are checked, and each identified value of the loop at either end of its 95 %
interval, one at a time), all as one batch of the simulated plant. The predicted RMS tracking
error of both gain sets is compared on each: gains predicted worse than the protocol's anywhere
are not written unless the user insists (``exo tune --write-even-if-worse``).

The replay is of a short window, the upright tare and the first ``WINDOW_CYCLES`` cycles of the
recording (the first carries the force ramp-in, where a loop's transient shows), with the wearer
the recording supports (:func:`exo_cli.twin.replay.wearer_motion`), each plant's mean
(:func:`exo_cli.twin.replay.mean_plant`): deterministic, so the two gain sets are compared on
the same motion without a noise draw between them. Without a recording (a plant file written by
hand, a source not found beside it) a simulated trial of the protocol on the twin stands in.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from exo_cli.plant.sim.params import SimParams

if TYPE_CHECKING:
    from exo_cli.protocol.load import Protocol
    from exo_cli.protocol.schema import ControllerConfig, PidConfig
    from exo_cli.twin.plantfile import PlantFile
    from exo_cli.twin.replay import Recording

#: cycles of the recording the check replays (after the upright tare)
WINDOW_CYCLES = 2
#: tuned over protocol RMS error above which the tuned gains are "worse": within half a percent the
#: two are the same gains or as good (the rule hands back the protocol's own gains, rounded to 1e-3,
#: where they already meet its margins), no prediction either way
SAME = 1.005
#: the identified [plant] values of the loop whose interval ends are checked one at a time
LOOP_KEYS = (
    "load_cell.lowpass_hz",
    "drive.velocity_bandwidth_hz",
    "drive.can_delay_s",
    "drive.sensor_delay_s",
    "interface.damping_n_s_per_m",
    "motor.coulomb_nm",
    "cable.slip_distance_m",
)


@dataclass(frozen=True)
class Variant:
    """One plant the gains are checked on: a label (``estimate``, ``<key> low``...) and its plant."""

    label: str
    params: SimParams


@dataclass(frozen=True)
class GainCheck:
    """The predicted RMS tracking error (N) of the protocol's and the tuned gains on each variant
    (NaN where the supervisor stopped the replay: it counts as worse), and what was replayed."""

    labels: tuple[str, ...]
    rmse_protocol_n: tuple[float, ...]
    rmse_tuned_n: tuple[float, ...]
    replayed: str  #: what the replay was of, in words
    cycles: tuple[int, ...]

    def ratio(self, i: int) -> float:
        """Tuned over protocol on variant ``i`` (inf where the tuned replay was stopped)."""
        t, p = self.rmse_tuned_n[i], self.rmse_protocol_n[i]
        if not math.isfinite(t):
            return math.inf
        if not math.isfinite(p):
            return 0.0
        return t / p if p > 0 else math.inf

    @property
    def worst(self) -> int:
        """The variant where the tuned gains fare worst against the protocol's."""
        return int(np.argmax([self.ratio(i) for i in range(len(self.labels))]))

    @property
    def worse(self) -> bool:
        """Whether the tuned gains are predicted worse than the protocol's on any variant (by more
        than ``SAME``)."""
        return self.ratio(self.worst) > SAME


def with_value(params: SimParams, key: str, value: float) -> SimParams:
    """``params`` with the dotted [plant] ``key`` set to ``value``."""
    section, _, name = key.partition(".")
    return replace(params, **{section: replace(getattr(params, section), **{name: value})})


def variants(pf: PlantFile, params: SimParams, stiffness_cases: Sequence[tuple[str, SimParams]]) -> list[Variant]:
    """The twin at its estimate, at the series stiffness's ends (``stiffness_cases``: label and
    plant, as the margins were checked) and at either end of each identified loop value's interval."""
    out = [Variant("estimate", params)]
    out += [Variant(f"series stiffness {label}", p) for label, p in stiffness_cases if label != "estimate"]
    found = pf.identifiable()
    for key in LOOP_KEYS:
        e = found.get(key)
        if e is None or e.ci95_low is None or e.ci95_high is None:
            continue
        out.append(Variant(f"{key} low end", with_value(params, key, max(float(e.ci95_low), 0.0))))
        out.append(Variant(f"{key} high end", with_value(params, key, float(e.ci95_high))))
    return out


def window(rec: Recording, cycles: int = WINDOW_CYCLES) -> tuple[int, list[int]]:
    """Ticks to replay (the tare and the first ``cycles`` complete cycles) and those cycles."""
    complete = rec.complete_cycles()[:cycles]
    cyc = np.asarray(rec.signals["cycle"])
    if not complete:
        return rec.n, []
    last = np.flatnonzero(cyc == complete[-1])
    return int(last[-1]) + 1, complete


def check_gains(
    rec: Recording,
    plants: Sequence[Variant],
    protocol_controller: ControllerConfig,
    tuned_pid: PidConfig,
    replayed: str,
) -> GainCheck:
    """Replay ``rec``'s window on every plant with the protocol's controller and with the same
    controller carrying ``tuned_pid``, as one batch; the RMS tracking error of each."""
    from exo_cli.twin.replay import mean_plant, rmse_tracking, simulate

    tuned = replace(protocol_controller, pid=tuned_pid)
    n_ticks, cycles = window(rec)
    batch = [mean_plant(v.params) for v in plants]
    sims = simulate(
        rec, batch + batch, controllers=[protocol_controller] * len(batch) + [tuned] * len(batch), n_ticks=n_ticks
    )

    def rmse(i: int) -> float:
        s = sims[i]
        return float("nan") if s.stop_reason else rmse_tracking(s.signals, cycles)

    k = len(batch)
    return GainCheck(
        labels=tuple(v.label for v in plants),
        rmse_protocol_n=tuple(rmse(i) for i in range(k)),
        rmse_tuned_n=tuple(rmse(k + i) for i in range(k)),
        replayed=replayed,
        cycles=tuple(cycles),
    )


def find_recording(pf: PlantFile, plant_path: Path, given: Path | None) -> tuple[Path | None, str]:
    """The recording to replay: ``given``, else the plant file's first source found beside it
    with the same sha256; and, when there is none, why (one phrase)."""
    from exo_cli.twin.replay import file_sha256

    if given is not None:
        return given, ""
    if not pf.sources:
        return None, "the plant file names no recording"
    for src in pf.sources:
        path = plant_path.parent / src.path
        if path.is_file():
            if src.sha256 and file_sha256(path) != src.sha256:
                continue
            return path, ""
    return None, f"its source {pf.sources[0].path} is not beside the plant file (or has changed)"


def stand_in_recording(protocol: Protocol, pf: PlantFile, cycles: int = WINDOW_CYCLES) -> Recording:
    """A simulated trial of ``protocol``'s first subject on the twin (``cycles`` cycles, seed 0),
    for a plant file without its recording."""
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.twin.plantfile import flatten
    from exo_cli.twin.replay import load_recording

    overrides: dict[str, object] = {f"subjects.*.plant.{k}": v for k, v in flatten(pf.plant).items()}
    overrides["timing.cycles"] = cycles
    proto = load_protocol(protocol.path, overrides)
    with tempfile.TemporaryDirectory(prefix="exo-tune-") as tmp:
        res = run_session(proto, [proto.subjects[0]], SessionOptions(out=Path(tmp), seed=0, force=True))
        return load_recording(res.outcomes[0].path)


def table(check: GainCheck) -> list[str]:
    """The check's lines: one per variant, both predicted RMS errors and their ratio."""
    head = f"    {'twin':44s} {'protocol gains':>15s} {'tuned gains':>12s} {'ratio':>7s}"
    out = [head]

    def n(x: float) -> str:
        return "stopped" if not math.isfinite(x) else f"{x:.2f} N"

    for i, label in enumerate(check.labels):
        r = check.ratio(i)
        out.append(
            f"    {label:44s} {n(check.rmse_protocol_n[i]):>15s} {n(check.rmse_tuned_n[i]):>12s} "
            f"{(f'{r:.3f}' if math.isfinite(r) else 'inf'):>7s}"
        )
    return out


def summary(check: GainCheck) -> str:
    """One sentence: better or worse, where, by how much."""
    i = check.worst
    r = check.ratio(i)
    est = check.labels.index("estimate")
    pe, te = check.rmse_protocol_n[est], check.rmse_tuned_n[est]
    if check.worse:
        where = check.labels[i]
        return (
            f"the tuned gains are predicted worse than the protocol's on the twin ({where}: "
            f"{check.rmse_tuned_n[i]:.2f} N against {check.rmse_protocol_n[i]:.2f} N)"
        )
    if r > 1.0 / SAME:
        return (
            f"the tuned gains are predicted as good as the protocol's on the twin (within {100 * (SAME - 1):.1f} %): "
            f"{te:.2f} N against {pe:.2f} N at the estimate"
        )
    return (
        f"the tuned gains are predicted better than the protocol's on the twin: {te:.2f} N against {pe:.2f} N "
        f"at the estimate, at most {r:.3f} x the protocol's over the interval ends"
    )
