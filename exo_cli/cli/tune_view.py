"""What ``exo tune`` prints and writes: the design rule's gains, crossover and margins (on the
designer's assumptions, or on a plant file's plant beside a protocol's own gains), the checking
replays of both gain sets on the twin (``exo_cli.twin.tune_check``: gains predicted worse than
the protocol's are not written unless asked), the load-cell cross-check's bounds the twin
supports, a copy of the protocol with both, the Bode figure."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from exo_cli.errors import ConfigError, ExoError, OutputExistsError

if TYPE_CHECKING:
    from exo_cli.control.loop_model import LoopModel
    from exo_cli.control.plant_tuning import PlantTuning
    from exo_cli.plant.sim.params import SimParams
    from exo_cli.protocol.load import Protocol
    from exo_cli.protocol.schema import PidConfig, SafetyConfig
    from exo_cli.twin.cross_check import CrossCheckBounds
    from exo_cli.twin.plantfile import PlantFile
    from exo_cli.twin.tune_check import GainCheck

TWO_PI = 2 * math.pi


def _hz(w: float) -> str:
    return f"{w:.1f} rad/s ({w / TWO_PI:.2f} Hz)" if math.isfinite(w) else "none"


def _db(x: float) -> str:
    return f"{x:.1f} dB" if math.isfinite(x) else "inf (never -180 deg)"


def _gains(pid: PidConfig) -> str:
    return (
        f"kp {pid.kp_rad_s_per_n:.4g} rad/s/N, ki {pid.ki_rad_s2_per_n:.4g} rad/s2/N, kd {pid.kd_rad_per_n:.4g} rad/N"
    )


def margin_rows(t: PlantTuning) -> list[tuple[str, float, LoopModel]]:
    """(row title, series stiffness N/m, loop) of the table: the tuned gains on the rule's model
    and on the plant's loop per stiffness case, then the protocol's gains per case."""
    est = next(c.series_stiffness_n_per_m for c in t.cases if c.label == "estimate")
    rows: list[tuple[str, float, LoopModel]] = [("tuned, rule's model", est, t.rule_loop)]
    rows += [
        (f"tuned, plant, {c.label}", c.series_stiffness_n_per_m, m) for c, m in zip(t.cases, t.tuned_loops, strict=True)
    ]
    if t.protocol_loops is not None:
        rows += [
            (f"protocol's, plant, {c.label}", c.series_stiffness_n_per_m, m)
            for c, m in zip(t.cases, t.protocol_loops, strict=True)
        ]
    return rows


def format_table(t: PlantTuning) -> list[str]:
    """Crossover and margins, one row per pair of gains and stiffness; ``!`` marks a margin below
    the rule's target (the tuned gains on the rule's model excepted: it is not the plant)."""
    d = t.inputs
    head = ("", "k_s", "crossover", "phase margin", "gain margin", "phase crossover")
    body = []
    for title, ks, m in margin_rows(t):
        plant = "plant" in title
        pm_low = plant and m.phase_margin_deg < d.phase_margin_deg - 0.05
        gm_low = plant and m.gain_margin_db < d.min_gain_margin_db - 0.05
        body.append(
            (
                title,
                f"{ks / 1000:.2f} N/mm",
                _hz(m.crossover_rad_s),
                f"{m.phase_margin_deg:.1f} deg" + (" !" if pm_low else ""),
                _db(m.gain_margin_db) + (" !" if gm_low else ""),
                _hz(m.phase_crossover_rad_s),
            )
        )
    rows = [head, *body]
    widths = [max(len(r[i]) for r in rows) + 2 for i in range(len(head))]
    return ["  " + "".join(f"{v:<{w}}" for v, w in zip(r, widths, strict=True)).rstrip() for r in rows]


def plant_lines(t: PlantTuning) -> list[str]:
    """The report of ``exo tune --plant-params``."""
    d, p = t.inputs, t.params
    lp = "none" if not math.isfinite(d.load_cell_filter_hz) else f"{d.load_cell_filter_hz:.1f} Hz"
    from exo_cli.control.loop_model import interface_tangent_stiffness

    est = next(c for c in t.cases if c.label == "estimate")
    k_i = interface_tangent_stiffness(p, t.operating_force_n)
    over = "over the series stiffness's 95 % interval" if t.interval is not None else "at the plant file's stiffness"
    out = [
        f"PID design rule (exo_cli/control/tuning.py) on the plant of {t.plant_path} at {t.operating_force_n:g} N: "
        f"PI, zero at {d.integral_ratio:g} x crossover; phase margin >= {d.phase_margin_deg:g} deg and gain margin "
        f">= {d.min_gain_margin_db:g} dB (Astrom & Murray, Feedback Systems, Sec. 10.3) on the plant's loop {over}",
        f"  plant: cable {p.cable.stiffness_n_per_m / 1000:.2f} N/mm in series with the interface's "
        f"{k_i / 1000:.2f} N/mm (tangent at {t.operating_force_n:g} N) = "
        f"{est.series_stiffness_n_per_m / 1000:.2f} N/mm; delays {p.drive.can_delay_s * 1e3:.2f} ms out + "
        f"{p.drive.sensor_delay_s * 1e3:.2f} ms back; load-cell filter {lp}; "
        f"velocity loop {d.velocity_bandwidth_hz:.1f} Hz",
    ]
    if t.interval is not None:
        iv = t.interval
        out.append(
            f"  series stiffness at {t.operating_force_n:g} N: {iv.estimate_n_per_m / 1000:.2f} N/mm, 95 % interval "
            f"{iv.low_n_per_m / 1000:.2f}-{iv.high_n_per_m / 1000:.2f} N/mm: {iv.source}; the ends scale cable and "
            "interface together"
        )
    else:
        out.append(
            f"  series stiffness at {t.operating_force_n:g} N: {est.series_stiffness_n_per_m / 1000:.2f} N/mm "
            "(the plant file gives no interval for it: checked at this value only)"
        )
    r = t.design
    out.append(
        f"  designed on the rule's model at the estimate, {est.series_stiffness_n_per_m / 1000:.2f} N/mm: crossover "
        f"{_hz(r.crossover_rad_s)}, {r.phase_margin_deg:.1f} deg, {_db(r.gain_margin_db)}: kp {r.kp_rad_s_per_n:.4g}, "
        f"ki {r.ki_rad_s2_per_n:.4g}"
    )
    where = "at the low end, the estimate and the high end" if t.interval is not None else "at the estimate"
    if t.scale < 1.0:
        out.append(f"  verified on the plant's loop {where}: those gains x{t.scale:.3f}, set by {t.limited_by}")
    else:
        out.append(f"  verified on the plant's loop {where}: both margins hold, gains kept")
    out.append(f"  tuned gains: {_gains(t.tuned_pid)}")
    if t.protocol_pid is not None:
        out.append(f"  protocol's:  {_gains(t.protocol_pid)}")
    out += format_table(t)
    out.append(
        "  (rule's model: static series stiffness, first-order velocity loop; plant: python-control on "
        "exo_cli/control/loop_model.py, with the interface's damper and the drive's velocity PI; "
        "! below the rule's target)"
    )
    return out


def nominal_lines() -> list[str]:
    """Today's ``exo tune`` (no plant file): the rule on the designer's assumptions."""
    from exo_cli.control.tuning import PidDesignInputs, design_pid

    d = PidDesignInputs()
    r = design_pid(d)
    return [
        "PID design rule (exo_cli/control/tuning.py): PI, zero at "
        f"{d.integral_ratio:g} x crossover, phase margin >= {d.phase_margin_deg:g} deg and gain margin >= "
        f"{d.min_gain_margin_db:g} dB (Astrom & Murray, Feedback Systems, Sec. 10.3) at the stiffest point",
        f"  series stiffness      {r.series_stiffness_n_per_m / 1000:.2f} N/mm",
        f"  crossover             {r.crossover_rad_s:.1f} rad/s ({r.crossover_rad_s / 6.2832:.2f} Hz)",
        f"  phase margin          {r.phase_margin_deg:.1f} deg",
        f"  gain margin           {r.gain_margin_db:.1f} dB",
        f"  kp_rad_s_per_n        {r.kp_rad_s_per_n:.4g}",
        f"  ki_rad_s2_per_n       {r.ki_rad_s2_per_n:.4g}",
        f"  kd_rad_per_n          {r.kd_rad_per_n:.4g}",
    ]


def cross_check_lines(b: CrossCheckBounds | None, safety: SafetyConfig) -> list[str]:
    """The cross-check's bounds from the twin beside the protocol's."""
    if b is None:
        return [
            "  load-cell cross-check: the plant file does not tell both transmissions with an interval; the "
            "protocol's bounds are kept"
        ]
    return [
        "  load-cell cross-check (exo_cli/twin/cross_check.py): current-implied force per N at the load cell "
        f"{b.gain_min:.3f}-{b.gain_max:.3f} (the transmissions' intervals x the per-cycle bend spread "
        f"{b.spread:.3f}); protocol's {safety.force_current_gain_min:.3f}-{safety.force_current_gain_max:.3f}"
    ]


def write_tuned_protocol(
    protocol: Protocol, t: PlantTuning, out: Path, *, force: bool, cross_check: CrossCheckBounds | None = None
) -> Path:
    """``protocol``'s text with the tuned gains (and ``cross_check``'s bounds in ``[safety]``),
    each with a comment line saying where they come from."""
    import hashlib

    from exo_cli.protocol.gains import write_protocol_with_gains

    sha = hashlib.sha256(t.plant_path.read_bytes()).hexdigest()[:12]
    from exo_cli.control.plant_tuning import worst_margins

    g = t.tuned_pid
    ks = [c.series_stiffness_n_per_m / 1000 for c in t.cases]
    pm, gm = worst_margins(t.tuned_loops)
    span = f"{min(ks):.2f}-{max(ks):.2f} N/mm" if len(ks) > 1 else f"{ks[0]:.2f} N/mm"
    note = (
        f"exo tune --plant-params {t.plant_path.name} (sha256 {sha}...) at {t.operating_force_n:g} N: at least "
        f"{pm:.1f} deg and {gm:.1f} dB on the plant's loop over k_s {span} "
        f"(rule: >= {t.inputs.phase_margin_deg:g} deg, >= {t.inputs.min_gain_margin_db:g} dB)"
    )
    gains = {"kp_rad_s_per_n": g.kp_rad_s_per_n, "ki_rad_s2_per_n": g.ki_rad_s2_per_n}
    if g.kd_rad_per_n or "kd_rad_per_n" in protocol.text:
        gains["kd_rad_per_n"] = g.kd_rad_per_n
    safety_note = (
        f"exo tune --plant-params {t.plant_path.name} (sha256 {sha}...): the load-cell cross-check narrowed to "
        "the twin's transmissions (exo_cli/twin/cross_check.py)"
    )
    return write_protocol_with_gains(
        protocol,
        gains,
        out,
        force=force,
        note=note,
        safety=cross_check.safety_values() if cross_check is not None else None,
        safety_note=safety_note,
    )


def tune_command(
    *,
    plant_params: Path | None,
    protocol_path: Path | None,
    out: Path | None,
    force: bool,
    operating_force_n: float,
    figures: Path | None,
    recording: Path | None = None,
    write_even_if_worse: bool = False,
) -> None:
    from exo_cli.protocol import load_protocol

    if plant_params is None:
        if protocol_path is not None or out is not None:
            raise ConfigError("--protocol and --out are used with --plant-params PLANT.toml (the plant to tune on).")
        for line in nominal_lines():
            typer.echo(line)
        if figures is not None:
            draw_bode(figures, None, force=force)
        return
    if out is not None and protocol_path is None:
        raise ConfigError("--out writes a copy of a protocol with the new gains: give --protocol P.toml too.")
    from exo_cli.control.plant_tuning import series_stiffness_interval, tune_on_plant
    from exo_cli.twin.plantfile import load_plant_file

    protocol = load_protocol(protocol_path) if protocol_path is not None else None
    pf = load_plant_file(plant_params)
    params = pf.sim_params(source=str(plant_params))
    interval = series_stiffness_interval(pf, params, operating_force_n, plant_params)
    rate = protocol.body.timing.rate_hz if protocol else 1000.0
    pid = protocol.body.controller.pid if protocol else None
    t = tune_on_plant(params, plant_params, rate, operating_force_n, pid, interval=interval)
    for line in plant_lines(t):
        typer.echo(line)
    bounds = None
    if protocol is not None:
        from exo_cli.twin.cross_check import cross_check_bounds

        bounds = cross_check_bounds(pf, protocol.body.safety)
        for line in cross_check_lines(bounds, protocol.body.safety):
            typer.echo(line)
    check = None
    if protocol is not None:
        check = replay_check(pf, plant_params, params, t, protocol, recording)
        for line in check_lines(check):
            typer.echo(line)
    if out is not None and protocol is not None and check is not None:
        from exo_cli.twin.tune_check import summary

        if out.exists() and not force:
            raise OutputExistsError(f"{out}: the file exists; use --force to overwrite it.")
        if check.worse and not write_even_if_worse:
            raise TuningWorseError(
                f"{out} not written: the tuned gains are predicted worse than the protocol's on the twin (above); "
                "pass --write-even-if-worse to write them anyway."
            )
        write_tuned_protocol(protocol, t, out, force=force, cross_check=bounds)
        what = "gains and the twin's [safety] cross-check bounds" if bounds is not None else "gains"
        typer.echo(f"wrote {out} ({protocol.path} with the tuned [controller.pid] {what})")
        if check.worse:
            typer.echo(f"  written as asked (--write-even-if-worse), though {summary(check)}.")
    if figures is not None:
        draw_bode(figures, t, force=force)


class TuningWorseError(ExoError):
    """The tuned gains are predicted worse than the protocol's on the twin: not written."""

    exit_code = 3


def replay_check(
    pf: PlantFile, plant_path: Path, params: SimParams, t: PlantTuning, protocol: Protocol, recording: Path | None
) -> GainCheck:
    """The checking replays (``exo_cli.twin.tune_check``) of the tuned and the protocol's gains."""
    from exo_cli.twin import tune_check
    from exo_cli.twin.replay import load_recording, wearer_motion

    path, why = tune_check.find_recording(pf, plant_path, recording)
    if path is not None:
        rec, motion = wearer_motion(load_recording(path))
        what = f"{path.name} (its upright tare and first {tune_check.WINDOW_CYCLES} cycles; wearer: {motion})"
    else:
        rec = tune_check.stand_in_recording(protocol, pf)
        what = (
            f"a simulated {tune_check.WINDOW_CYCLES}-cycle trial of {protocol.path.name} on the twin ({why}; "
            "--recording names one)"
        )
    plants = tune_check.variants(pf, params, [(c.label, c.params) for c in t.cases])
    return tune_check.check_gains(rec, plants, protocol.body.controller, t.tuned_pid, what)


def check_lines(check: GainCheck) -> list[str]:
    """The checking replays' report: what was replayed, the table, the verdict."""
    from exo_cli.twin.tune_check import summary, table

    return [
        f"  checked by replaying {check.replayed} on the twin at its estimate and the ends of its intervals, "
        f"predicted RMS tracking error over cycles {list(check.cycles)}:",
        *table(check),
        f"  {summary(check)}.",
    ]


def bode_loops(t: PlantTuning | None) -> list[tuple[str, Any]]:
    """The loops the Bode figure draws for a tuning (the figure's default otherwise): the tuned
    gains on the plant's loop at the estimate and, with an interval, at its stiff end (where the
    gain margin is smallest), and the protocol's gains at the estimate."""
    if t is None:
        return []
    f = f"{t.operating_force_n:g} N"
    loops: list[tuple[str, Any]] = [(f"tuned, plant's loop at {f}", t.plant_loop)]
    for case, loop in zip(t.cases, t.tuned_loops, strict=True):
        if case.label == "high end":
            ks = case.series_stiffness_n_per_m / 1000
            loops.append((f"tuned, at the interval's stiff end ({ks:.1f} N/mm)", loop))
    if t.protocol_loop is not None:
        loops.append(("protocol's gains, same plant", t.protocol_loop))
    return loops


def draw_bode(folder: Path, t: PlantTuning | None, *, force: bool) -> None:
    from exo_cli.figures.loop_figs import BODE_FIGURE, loop_bode
    from exo_cli.figures.output import save_figure
    from exo_cli.figures.registry import FigureContext

    loops = bode_loops(t)
    ctx = FigureContext(extra={"loops": loops} if loops else {})
    paths = [folder / f"{BODE_FIGURE}.{fmt}" for fmt in ("png", "pdf")]
    for path in paths:
        if path.exists() and not force:
            raise OutputExistsError(f"{path}: the figure exists; use --force to overwrite.")
    folder.mkdir(parents=True, exist_ok=True)
    fig = loop_bode(ctx)
    for path in paths:
        save_figure(fig, path, path.suffix[1:])
        typer.echo(f"wrote {path}")
