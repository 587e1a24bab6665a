"""--realtime for the simulated plant, the outlet's clean absence without pylsl, and exo watch."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.protocol import load_protocol
from exo_cli.run.clock import PacedSimClock
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.schema import SIGNAL_NAMES

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
TINY = {
    "timing.cycles": 1,
    "timing.flexion_s": 1.5,
    "timing.extension_s": 1.5,
    "timing.lead_in_s": 0.6,
    "timing.tare_s": 0.2,
    "timing.lead_out_s": 0.2,
    "timing.ramp_s": 0.1,
}
runner = CliRunner()


def signals(path: Path) -> np.ndarray:
    with h5py.File(path, "r") as f:
        return np.column_stack([f["signals"][n][()].astype(np.float64) for n in SIGNAL_NAMES])


def test_paced_clock_holds_ticks_to_their_deadlines() -> None:
    clock = PacedSimClock(1000.0)
    starts = []
    clock.start()
    for k in range(200):
        clock.wait(k)
        starts.append(time.perf_counter_ns() - clock.t0_ns)
    # never early (a lower bound: it holds whatever the machine's speed)
    assert all(s >= k * 1_000_000 for k, s in enumerate(starts))


def test_realtime_trial_takes_its_duration_and_writes_the_same_file(tmp_path: Path) -> None:
    proto = load_protocol(PROTOCOL, overrides=TINY)
    s1 = proto.subject("S1")
    fast = run_session(proto, [s1], SessionOptions(out=tmp_path / "fast", record_clock=True))
    t0 = time.perf_counter()
    paced = run_session(proto, [s1], SessionOptions(out=tmp_path / "paced", realtime=True, record_clock=True))
    wall = time.perf_counter() - t0
    assert fast.outcomes[0].status == paced.outcomes[0].status == "complete"
    assert wall >= proto.body.timing.duration_s  # 1x: not faster than the trial itself
    np.testing.assert_array_equal(signals(fast.outcomes[0].path), signals(paced.outcomes[0].path))
    with h5py.File(paced.outcomes[0].path, "r") as f:
        clock = f["clock"]
        assert bool(clock.attrs["trial_time_is_wall_time"])
        tt, lsl = clock["trial_time"][()], clock["lsl_time"][()]
    # a pair at the start and one per flush, on one line of slope 1 (the two clocks agree)
    assert tt[0] == 0.0 and tt.size >= 3 and np.all(np.diff(tt) > 0)
    assert tt[-1] >= proto.body.timing.duration_s - 0.2  # through the whole trial
    np.testing.assert_allclose(lsl - tt, lsl[0], atol=5e-4)
    with h5py.File(fast.outcomes[0].path, "r") as f:
        assert not bool(f["clock"].attrs["trial_time_is_wall_time"]) and f["clock/trial_time"].shape == (1,)


def test_realtime_is_for_the_simulated_plant(tmp_path: Path) -> None:
    res = runner.invoke(app, ["run-trial", str(PROTOCOL), "--plant", "rig", "--realtime", "-o", str(tmp_path)])
    assert res.exit_code == 2 and "--realtime" in res.output


def test_without_pylsl_the_trial_runs_and_one_line_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import exo_cli.stream.lsl as lsl

    monkeypatch.setattr(lsl, "unavailable_reason", lambda: "pylsl is not installed (pip install 'exo-cli[stream]')")
    proto = tmp_path / "p.toml"
    proto.write_text(PROTOCOL.read_text().replace('name = "stoop-8s"', f'name = "nolsl-{uuid.uuid4().hex[:6]}"'))
    res = runner.invoke(app, ["run-trial", str(proto), "-s", "S1", "--cycles", "1", "-q", "-o", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    notes = [line for line in res.stderr.splitlines() if "LSL" in line]
    assert notes == ["note: no LSL stream and no /clock table: pylsl is not installed (pip install 'exo-cli[stream]')."]
    (path,) = (tmp_path / "o").glob("*.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "complete" and "clock" not in f


def test_no_stream_opens_no_outlet_but_keeps_the_clock(tmp_path: Path) -> None:
    pytest.importorskip("pylsl")
    res = runner.invoke(
        app, ["run-trial", str(PROTOCOL), "-s", "S1", "--cycles", "1", "-q", "--no-stream", "-o", str(tmp_path)]
    )
    assert res.exit_code == 0 and "LSL stream:" not in res.stderr
    (path,) = tmp_path.glob("*.h5")
    with h5py.File(path, "r") as f:
        assert "clock" in f and "signals_source_id" not in f["clock"].attrs


def test_watch_snapshot_of_a_running_realtime_trial(tmp_path: Path) -> None:
    """exo watch --snapshot on a --realtime trial running beside it (this machine only)."""
    pylsl = pytest.importorskip("pylsl")
    name = f"watchtest-{uuid.uuid4().hex[:6]}"
    proto = load_protocol(PROTOCOL, overrides={**TINY, "timing.cycles": 2, "name": name})
    done = threading.Event()

    def run() -> None:
        try:
            run_session(
                proto,
                [proto.subject("S2")],
                SessionOptions(out=tmp_path, stream=True, realtime=True, stream_wait_s=20.0),
            )
        finally:
            done.set()

    th = threading.Thread(target=run)
    th.start()
    try:
        # the trial waits for a receiver: this one, which lets it start
        found = pylsl.resolve_byprop("name", f"exo-{name}-S2", timeout=20)
        assert found
        gate = pylsl.StreamInlet(found[0])
        gate.open_stream(timeout=10)
        mk = pylsl.StreamInlet(pylsl.resolve_byprop("name", f"exo-{name}-S2-markers", timeout=20)[0])
        mk.open_stream(timeout=10)
        png = tmp_path / "snap.png"
        res = runner.invoke(app, ["watch", f"exo-{name}-S2", "--snapshot", str(png), "--after", "1.5"])
        assert res.exit_code == 0, res.output
        assert png.stat().st_size > 20_000
        assert "samples received" in res.stdout and " 0 samples" not in res.stdout
        again = runner.invoke(app, ["watch", f"exo-{name}-S2", "--snapshot", str(png), "--after", "0.1"])
        assert again.exit_code == 1 and "exists" in again.output  # never overwritten without --force
    finally:
        th.join()
    assert done.is_set()


def test_watch_without_a_stream_is_one_sentence() -> None:
    pytest.importorskip("pylsl")
    res = runner.invoke(app, ["watch", f"nothing-{uuid.uuid4().hex}", "--timeout", "0.5", "--snapshot", "/tmp/x.png"])
    assert res.exit_code == 1 and "no exo-cli LSL stream matching" in res.output
