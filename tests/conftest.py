"""Shared fixtures: the bundled protocol and small simulated sessions."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"

os.environ.setdefault("MPLBACKEND", "Agg")
# Bytecode is written for what the tests import, in this process and the ones it starts (the
# workers, every `exo` a test runs), where PYTHONDONTWRITEBYTECODE=1 would have each of them
# compile numba, scipy, pandas ... from source again (issue #30: the README's test command no
# longer compiles the whole environment at install, 11 000 files in 18 s, of which the tests
# import about 4 000; writing them as they are first imported cost the parallel run no time
# measurable against its spread). The environment ends as `--compile-bytecode` left it, less
# the modules nothing imports.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
# LSL streams of the tests (every run-trial opens an outlet) are found from this machine only
os.environ.setdefault("LSLAPICFG", str(ROOT / "tests" / "stream" / "lsl_api_local.cfg"))


@pytest.fixture(scope="session")
def protocol_path() -> Path:
    return PROTOCOL


@pytest.fixture(scope="session")
def sim_session(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    """The paper's session, shortened to 3 cycles, closed and open loop (files on disk)."""
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    out = tmp_path_factory.mktemp("session")
    proto = load_protocol(PROTOCOL)
    files: dict[str, list[Path]] = {}
    for mode in ("closed-loop", "open-loop"):
        res = run_session(proto, proto.subjects, SessionOptions(mode=mode, cycles=3, out=out, seed=0))
        files[mode] = [o.path for o in res.outcomes]
    return files


# Tests that run a 1 kHz loop against an emulator in real time (their 10 ms / 20 ms drive and IMU
# timeouts, deadlines and stops are what they test): marked realtime. In the README's one parallel
# run they are one xdist group (REALTIME_GROUP, with the slow rig tests that check no timing), so
# one worker runs them one after another while the other runs the rest: two 1 kHz loops never
# share two cores, and that worker's core is not left idle for their 90 s of mostly waiting, as a
# second, serial run after the parallel one left it (issue 30: 96 s of wall time, 1 core busy).
# `pytest -m realtime` runs them alone, serially, on a quiet machine (a lab PC's figures).
_REALTIME_MODULES = ("tests/stream/test_record.py",)
REALTIME_GROUP = "realtime"


# Folders and modules whose tests are each many seconds (measured with --durations): sent first.
_LONG_FIRST = (
    "tests/twin/",
    "tests/study/",
    "tests/docs/",
    "tests/sweep/",
    "tests/control/test_plant_tuning.py",
    "tests/cli/test_tune_cmd.py",
    "tests/run/test_full_disk.py",
)  # (the slow rig trials are xdist group REALTIME_GROUP, which goes first as the largest group)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "realtime: a real-time loop against an emulator (one at a time, on one worker of a parallel run; "
        "alone: pytest -m realtime)",
    )
    config.addinivalue_line(
        "markers",
        "shared_cores: a test of a real-time module (a slow rig test, or one of _REALTIME_MODULES) whose "
        "assertions are about the file, the bus and the messages, none about a deadline, a timeout or "
        "lateness: not marked realtime (a slow rig test is still in xdist group realtime, one rig loop at a "
        "time)",
    )


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """``pytest -m realtime`` (the real-time tests alone, serially) collects only where real-time
    tests are (tests/rig and the modules above): importing every other test module, to deselect
    all of its tests, cost that run 7-10 s. Any other selection collects everything, as usual."""
    if config.option.markexpr != "realtime" or not collection_path.is_relative_to(ROOT / "tests"):
        return None
    rel = collection_path.relative_to(ROOT).as_posix()
    keep = ("tests/rig", *_REALTIME_MODULES)
    if any(rel == k or rel.startswith(k + "/") or k.startswith(rel + "/") for k in keep) or rel == "tests":
        return None
    if collection_path.name == "conftest.py":
        return None
    return True


#: set by the controller of a parallel run for its workers: the file the warm-up writes when done
_WARM_ENV = "EXO_TEST_WARM_DONE"
_WARM_CODE = """
import sys, tempfile
from pathlib import Path
done = Path(sys.argv[1])
try:
    from exo_cli.analysis import analyze_files
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    proto = load_protocol(Path(sys.argv[2]))
    with tempfile.TemporaryDirectory() as out:
        res = run_session(proto, proto.subjects[:1], SessionOptions(cycles=1, out=Path(out), seed=0))
        analyze_files([o.path for o in res.outcomes])
    done.write_text("ok")
except BaseException as err:
    done.write_text(f"failed: {err!r}")
    raise
"""
_warm_up: list[subprocess.Popen[bytes]] = []  # the controller's warm-up process


def pytest_sessionstart(session: pytest.Session) -> None:
    """Under pytest-xdist, as the workers start: one short simulated trial, analysed, in a process
    of its own, so numba compiles the simulation's and the analysis's kernels once into its
    on-disk cache (about 19 s of one core from a clean clone) while the workers import and collect
    the tests on the other; each worker waits for it before its first test
    (:func:`pytest_collection_finish`). Otherwise both workers, and every ``exo`` process the
    tests start meanwhile, compile them at the same time; with a warm cache this costs a second."""
    config = session.config
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    import compileall
    import tempfile

    import exo_cli

    # the package's bytecode, written once before the workers start (they would each compile
    # its 200 modules at the same moment otherwise; see sys.dont_write_bytecode above)
    compileall.compile_dir(str(Path(exo_cli.__file__).parent), quiet=1)
    done = Path(tempfile.mkdtemp(prefix="exo-warm-")) / "done"
    os.environ[_WARM_ENV] = str(done)  # the workers, spawned after this hook, inherit it
    _warm_up.append(subprocess.Popen([sys.executable, "-c", _WARM_CODE, str(done), str(PROTOCOL)]))


def pytest_collection_finish(session: pytest.Session) -> None:
    """A worker of a parallel run waits for the controller's warm-up (:func:`pytest_sessionstart`)
    before its first test; a warm-up that failed only costs the compilation it would have saved."""
    done = os.environ.get(_WARM_ENV)
    if not hasattr(session.config, "workerinput") or not done:
        return
    import time

    deadline = time.monotonic() + 600
    while not Path(done).exists() and time.monotonic() < deadline:
        time.sleep(0.05)


def pytest_sessionfinish(session: pytest.Session) -> None:
    for proc in _warm_up:
        proc.wait()


def _uses_module_fixture(item: pytest.Item) -> bool:
    """Whether the test uses a module- or class-scoped fixture (directly or through another)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(defs and defs[-1].scope in ("module", "class") for defs in info.name2fixturedefs.values())


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        path = str(item.fspath).replace("\\", "/")
        shared = item.get_closest_marker("shared_cores") is not None
        rig_slow = "/tests/rig/" in path and item.get_closest_marker("slow") is not None
        if (rig_slow or path.endswith(_REALTIME_MODULES)) and not shared:
            item.add_marker(pytest.mark.realtime)
        if rig_slow or item.get_closest_marker("realtime") is not None:
            item.add_marker(pytest.mark.xdist_group(REALTIME_GROUP))
        # Under pytest-xdist a worker runs the tests it is sent in the order sent, and pytest tears a
        # module's fixtures down whenever the next test is from another module: a module fixture (a
        # simulated trial, a sweep table) was built again for nearly every test of its module, on
        # both workers. The tests of a module that shares one run on one worker, one after another
        # (--dist loadgroup), so it is built once.
        if item.get_closest_marker("xdist_group") is None and _uses_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(f"module:{item.nodeid.split('::')[0]}"))
    if hasattr(config, "workerinput"):
        # pytest-xdist hands tests out in this order (module groups first, the largest first): the
        # folders whose tests each run whole trials, identifications or sweeps go first, so the
        # last minute is not one worker finishing a long test while the other waits. The same
        # stable sort on every worker keeps their collections equal, as xdist requires.
        items.sort(key=lambda it: not it.nodeid.startswith(_LONG_FIRST))
