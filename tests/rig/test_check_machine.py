"""``exo check-machine``: cyclictest's histogram parsed (a fake cyclictest on PATH prints a known
one), the rig file's priority and CPU passed to it, the verdict on the rig file's timeouts, and the
built-in stall probe when cyclictest is absent. No timing is asserted."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.rig.machine import HISTOGRAM_US, cyclictest_command, judge, late_episodes_1ms, parse_histogram


def histogram(buckets: dict[int, int], overflows: int, max_us: int) -> str:
    """cyclictest's --histfile format (rt-tests 2.x, one thread)."""
    lines = ["# Histogram"] + [f"{b:06d} {buckets.get(b, 0):06d}" for b in range(0, 2000)]
    total = sum(buckets.values())
    lines += [
        f"# Total: {total:09d}",
        "# Min Latencies: 00012",
        "# Avg Latencies: 00041",
        f"# Max Latencies: {max_us:05d}",
        f"# Histogram Overflows: {overflows:05d}",
        "# Histogram Overflow at cycle number:",
        "# Thread 0: 00475 04017",
        "",
    ]
    return "\n".join(lines)


#: 10 000 wake-ups: p99 150 us, p99.9 400 us, 6 between 1 and 2 ms, 4 beyond the histogram, max 35 ms
BUCKETS = {**{20 + i: 245 for i in range(40)}, 150: 150, 400: 40, 1500: 6}
TEXT = histogram(BUCKETS, overflows=4, max_us=35_000)


def test_parse_histogram() -> None:
    f = parse_histogram(TEXT)
    assert f.samples == 10_000 and f.source == "cyclictest"
    assert (f.p99_s, f.p999_s, f.max_s) == pytest.approx((150e-6, 400e-6, 35e-3))
    assert 20e-6 <= f.median_s <= 60e-6
    assert f.late_1ms == 10 and f.late_per_10k == pytest.approx(10.0)


def test_a_percentile_in_the_overflows_is_the_maximum() -> None:
    f = parse_histogram(histogram({30: 900}, overflows=100, max_us=12_345))
    assert f.p99_s == pytest.approx(12.345e-3) and f.late_1ms == 100


@pytest.mark.parametrize("text", ["", "hello\n", "# Histogram\n000001 000000\n# Max Latencies: 00010\n"])
def test_not_a_histogram(text: str) -> None:
    with pytest.raises(ValueError):
        parse_histogram(text)


def test_the_command_line_follows_the_rig_file() -> None:
    cmd = cyclictest_command("cyclictest", 20, 80, 1, True, "/tmp/h")
    assert cmd[:1] == ["cyclictest"] and "-m" in cmd and cmd[cmd.index("-p") + 1] == "80"
    assert cmd[cmd.index("-a") + 1] == "1" and cmd[cmd.index("-h") + 1] == str(HISTOGRAM_US)
    assert "--histfile=/tmp/h" in cmd and cmd[cmd.index("-i") + 1] == "1000"
    normal = cyclictest_command("cyclictest", 20, 0, -1, False, "/tmp/h")
    assert "--policy=other" in normal and "-p" not in normal and "-a" not in normal and "-m" not in normal


def test_verdict() -> None:
    f = parse_histogram(TEXT)
    v = judge(f, {"drive timeout": 0.010, "IMU timeout": 0.050})
    assert [ok for ok, _ in v.timeouts] == [False, True] and not v.holds_timeouts
    assert [ok for ok, _ in v.absolute] == [True, True, False]  # p99, p99.9, the 1-in-10 000 count
    assert "p99 <= 300 us" in v.loop_budget and "p99.9 <= 900 us" in v.loop_budget
    assert "12.0 per 10 000" in v.loop_budget


def test_late_episodes_count_like_cyclictest() -> None:
    lat = np.zeros(100)
    lat[10:30] = 0.005  # one stall: 20 late ticks, one episode
    lat[50] = 0.002
    assert late_episodes_1ms(lat) == 2 and late_episodes_1ms(np.zeros(0)) == 0


def _fake_cyclictest(folder: Path, text: str) -> Path:
    folder.mkdir()
    exe = folder / "cyclictest"
    exe.write_text(
        "#!/bin/sh\n"
        f'echo "$@" > "{folder}/args"\n'
        'for a in "$@"; do case "$a" in --histfile=*) out="${a#--histfile=}";; esac; done\n'
        f'cp "{folder}/hist.txt" "$out"\n'
    )
    (folder / "hist.txt").write_text(text)
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    return folder


def test_check_machine_with_cyclictest(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bin_dir = _fake_cyclictest(tmp_path / "bin", TEXT)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    rig = tmp_path / "rig.toml"
    rig.write_text(
        '[can]\ninterface = "virtual"\nchannel = "c"\n[imu]\nport = "/dev/null"\n'
        "[realtime]\npriority = 70\ncpu = 1\n[limits]\ndrive_timeout_s = 0.01\nimu_timeout_s = 0.05\n"
    )
    res = CliRunner().invoke(app, ["check-machine", "--rig", str(rig), "--seconds", "1"])
    args = (bin_dir / "args").read_text().split()
    assert args[args.index("-p") + 1] == "70" and args[args.index("-a") + 1] == "1" and "-m" in args
    out = res.output
    assert "machine floor (cyclictest, SCHED_FIFO 70, CPU 1, 10000 wake-ups" in out
    assert "p99 150 us, p99.9 400 us, max 35000 us; later than 1 ms: 10 (10.0 per 10 000)" in out
    assert "NO   drive timeout 10 ms" in out and "yes  IMU timeout 50 ms" in out
    assert "CANNOT hold the rig file's timeouts" in out and res.exit_code == 1


def test_check_machine_without_cyclictest_uses_the_stall_probe(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil
    import sys

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "python").symlink_to(sys.executable)
    monkeypatch.setenv("PATH", str(bin_dir))
    assert shutil.which("cyclictest") is None
    res = CliRunner().invoke(app, ["check-machine", "--seconds", "1"])
    out = res.output
    assert (
        "cyclictest is not installed (Debian/Ubuntu: apt-get install rt-tests): using the built-in stall probe" in out
    )
    assert "machine floor (stall probe" in out and "lateness median" in out
    assert "timeouts of the defaults (no --rig):" in out and "drive timeout 10 ms" in out
    assert res.exit_code in (0, 1) and "verdict:" in out and "Traceback" not in out


def test_check_machine_bad_rig_file_exits_2(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(
        '[can]\ninterface = "virtual"\nchannel = "c"\n[imu]\nport = "/dev/null"\n[realtime]\npriority = 120\n'
    )
    res = CliRunner().invoke(app, ["check-machine", "--rig", str(rig), "--seconds", "1"])
    assert res.exit_code == 2 and "realtime.priority must be at most 99" in res.output
