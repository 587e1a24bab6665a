"""Fuzz every reader of exo-cli with structured mutations of real files (issue #26).

Seeds are valid files written in the run: a trial file (``exo-trial/1``, with /clock and
force_ref_law), a plant file (``exo-plant/1``), a CSV and a MAT v5 / v7.3 recording with their
import maps, an XDF recording (written from the XDF specification) and a sweep table (a small
``exo sweep``). Hypothesis draws mutation plans: shapes, dtypes, attributes, chunk layouts,
declared sizes, NaN/inf runs, truncation, byte damage, text where numbers belong. Each mutated
file goes through the reader the CLI uses for it; a reader may succeed or refuse with the CLI's
one-sentence error (``ExoError``). Anything else is a finding: a traceback (another exception),
a warning (numpy, pandas, h5py ...: anything but the reader's own ``TrialFileWarning``), a
traceback printed by a library's logger, or a case that runs longer than ``--case-timeout``.

    python benchmarks/fuzz_readers.py --seconds 60                  # all readers, 60 s in all
    python benchmarks/fuzz_readers.py --seconds 600 --readers trial,xdf --out fuzz-out
    python benchmarks/fuzz_readers.py --memory 30 --out fuzz-out    # peak memory of exo analyze

``--memory N`` measures the peak resident memory of ``exo analyze`` (a subprocess each, its
``ru_maxrss`` from ``os.wait4``) on N fuzzed trial files against the valid file they came from,
and prints the ratios. The script prints cases per reader and every finding (kept under
``--out/findings``). Runs for a set time; findings make the exit status 1.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import io
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
READERS = ("trial", "plant", "csv", "mat5", "mat73", "xdf", "sweep", "study")

# --- seeds --------------------------------------------------------------------------------------


def _xdf_varlen(n: int) -> bytes:
    return struct.pack("<BB", 1, n) if n < 256 else struct.pack("<BI", 4, n) if n < 2**32 else struct.pack("<BQ", 8, n)


def _xdf_chunk(tag: int, content: bytes) -> bytes:
    body = struct.pack("<H", tag) + content
    return _xdf_varlen(len(body)) + body


@dataclass
class XdfPlan:
    """An XDF recording from the specification (https://github.com/sccn/xdf), with knobs a
    mutation turns: the channel count the header declares, a sample count a chunk declares, a
    channel format, values and stamps."""

    stamps: np.ndarray
    values: np.ndarray
    labels: list[str]
    fmt: str = "double64"
    declared_channels: int | None = None
    declared_samples: int | None = None  # in the first samples chunk
    markers: list[str] = field(default_factory=lambda: ["start", "stop"])
    source_id: str = ""
    chunk: int = 100

    def bytes(self) -> bytes:
        nch = self.declared_channels if self.declared_channels is not None else len(self.labels)
        chans = "".join(f"<channel><label>{lab}</label></channel>" for lab in self.labels)
        hdr = (
            f'<?xml version="1.0"?><info><name>emg</name><type>EMG</type><channel_count>{nch}</channel_count>'
            f"<nominal_srate>100.0</nominal_srate><channel_format>{self.fmt}</channel_format>"
            f"<source_id>{self.source_id}</source_id><desc><channels>{chans}</channels></desc></info>"
        )
        mk = (
            '<?xml version="1.0"?><info><name>markers</name><type>Markers</type><channel_count>1</channel_count>'
            "<nominal_srate>0</nominal_srate><channel_format>string</channel_format><source_id>m</source_id></info>"
        )
        out = bytearray(b"XDF:")
        out += _xdf_chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
        out += _xdf_chunk(2, struct.pack("<I", 1) + hdr.encode())
        out += _xdf_chunk(2, struct.pack("<I", 2) + mk.encode())
        width = {"double64": ("<f8", 8), "float32": ("<f4", 4), "int16": ("<i2", 2), "int32": ("<i4", 4)}
        for k, lo in enumerate(range(0, len(self.stamps), self.chunk)):
            stamps = self.stamps[lo : lo + self.chunk]
            n = self.declared_samples if (k == 0 and self.declared_samples is not None) else len(stamps)
            body = bytearray(struct.pack("<I", 1) + _xdf_varlen(n))
            for i, ts in enumerate(stamps):
                body += struct.pack("<Bd", 8, float(ts))
                if self.fmt == "string":
                    for v in self.values[lo + i]:
                        b = str(v).encode()
                        body += _xdf_varlen(len(b)) + b
                else:
                    code, _ = width.get(self.fmt, ("<f8", 8))
                    body += np.asarray(self.values[lo + i]).astype(code).tobytes()
            out += _xdf_chunk(3, bytes(body))
        for i, m in enumerate(self.markers):
            b = m.encode()
            out += _xdf_chunk(
                3, struct.pack("<I", 2) + _xdf_varlen(1) + struct.pack("<Bd", 8, 1.0 + i) + _xdf_varlen(len(b)) + b
            )
        out += _xdf_chunk(4, struct.pack("<Idd", 1, 5.0, 0.001))
        return bytes(out)


def seed_xdf_plan(trial_time: np.ndarray) -> XdfPlan:
    n = 300
    stamps = 1000.0 + np.arange(n) / 100.0
    rng = np.random.default_rng(0)
    return XdfPlan(stamps=stamps, values=rng.normal(size=(n, 2)), labels=["EMG1", "EMG2"])


def make_seeds(out: Path, readers: Sequence[str] = READERS) -> dict[str, dict[str, Path]]:
    """Valid files, one (or a few) per reader, and what each reader needs beside it."""
    import h5py
    import scipy.io

    from exo_cli.analysis.synthetic import SyntheticSpec, write_synthetic_trial
    from exo_cli.io.mat73 import write_mat73

    out.mkdir(parents=True, exist_ok=True)
    seeds: dict[str, dict[str, Path]] = {}
    trial = out / "seed_trial.h5"
    if not trial.exists():
        write_synthetic_trial(trial, SyntheticSpec(cycles=6, seed=3))
        with h5py.File(trial, "r+") as f:
            ref = f["signals/force_ref"][()]
            if "force_ref_law" in f["signals"]:  # written by the writer (NaN when not given)
                del f["signals/force_ref_law"]
            f["signals"].create_dataset("force_ref_law", data=ref - 8.0 * (ref < 20), chunks=True)
            t = f["signals/time"][()]
            g = f.create_group("clock")
            g.create_dataset("trial_time", data=t[::1000])
            g.create_dataset("lsl_time", data=1000.0 + t[::1000])
    seeds["trial"] = {"file": trial}
    plant = out / "seed_plant.toml"
    if not plant.exists():
        from exo_cli.twin.plantfile import Estimate, Fit, PlantFile, Source, plant_file_text

        pf = PlantFile(
            plant={"cable": {"mu": 0.13, "stiffness_n_per_m": 35000.0}, "interface": {"stiffness_scale": 1.4}},
            parameters={
                "cable.mu": Estimate(0.13, 0.11, 0.15, "regression"),
                "drive.current_bandwidth_hz": Estimate(2000.0),
            },
            lumped={},
            fit=Fit(cycles=(1, 3), twin={"motor_current": 95.0}, nominal={"motor_current": 60.0}),
            sources=(Source("S1.h5", "ab" * 32, (0, 2)),),
            software_version="0.1.0",
            created_utc="2026-12-14T00:00:00Z",
            notes="seed",
        )
        plant.write_text(plant_file_text(pf), encoding="utf-8")
    seeds["plant"] = {"file": plant}
    # CSV: the shipped DAQ example, cut to 12 s
    csv = out / "seed.csv"
    if not csv.exists():
        lines = (ROOT / "data" / "daq_example.csv").read_text(encoding="utf-8").splitlines()
        csv.write_text("\n".join(lines[:3000]) + "\n", encoding="utf-8")
    cmap = out / "seed_map.toml"
    if not cmap.exists():
        text = (ROOT / "data" / "daq_example_map.toml").read_text(encoding="utf-8")
        cmap.write_text(text.replace('created_utc = "2024-05-02T10:00:00Z"', 'created_utc = "2024-05-02T10:00:00Z"'))
    seeds["csv"] = {"file": csv, "map": cmap}
    # MAT: the same columns as variables
    import pandas as pd

    frame = pd.read_csv(csv, comment="#")
    variables = {c: frame[c].to_numpy(dtype=np.float64) for c in frame.columns}
    mmap = out / "seed_mat_map.toml"
    if not mmap.exists():
        mmap.write_text(cmap.read_text().replace('format = "csv"', 'format = "mat"').replace('comment = "#"', ""))
    mat5 = out / "seed5.mat"
    if not mat5.exists():
        scipy.io.savemat(mat5, variables, do_compression=True)
    seeds["mat5"] = {"file": mat5, "map": mmap}
    mat73 = out / "seed73.mat"
    if not mat73.exists():
        write_mat73(mat73, variables)
    seeds["mat73"] = {"file": mat73, "map": mmap}
    xdf = out / "seed.xdf"
    if not xdf.exists():
        xdf.write_bytes(seed_xdf_plan(np.zeros(1)).bytes())
    seeds["xdf"] = {"file": xdf, "trial": trial}
    if "sweep" in readers:  # a small exo sweep (a few seconds)
        sweep = out / "seed_sweep.parquet"
        if not sweep.exists():
            _make_sweep(out, sweep)
        seeds["sweep"] = {"file": sweep}
    if "study" in readers:  # a small exo study, run (a few seconds)
        study = out / "seed_study"
        if not (study / "study.toml").exists():
            _make_study(out, study)
        seeds["study"] = {"file": study}
    return seeds


#: the fewest trials that give `exo study analyze` its statistics: 2 subjects x 2 conditions
#: (a paired t-test), 1 short cycle each, simulated subjects (EMG included)
STUDY_TIMING = (
    '"timing.cycles" = 1, "timing.flexion_s" = 2.0, "timing.extension_s" = 2.0, '
    '"timing.lead_in_s" = 1.0, "timing.ramp_s" = 0.4, "timing.lead_out_s" = 0.2'
)


def _make_study(out: Path, dest: Path) -> None:
    work = out / "study_src"
    work.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "protocols" / "stoop-8s.toml", work / "stoop-8s.toml")
    off = '"controller.impedance.stiffness_n" = 0.0, "controller.impedance.damping_n_s_per_rad" = 0.0'
    (work / "study.toml").write_text(
        'schema = "exo-study/1"\nname = "fuzz"\nprotocol = "stoop-8s.toml"\nsubjects = ["P01", "P02"]\n'
        'outcomes = ["tracking.rmse_n", "hysteresis.loop_area_an", "model.extensor_force_mean_n", '
        '"emg.mean_pct_mvc@LT_L1_L:cycle"]\n'
        '[order]\ndesign = "williams"\nseed = 3\nrest_s = 0.0\n\n'
        f'[[conditions]]\nid = "off"\nlabel = "transparent"\nset = {{ {off}, {STUDY_TIMING} }}\n'
        f'[[conditions]]\nid = "on"\nset = {{ {STUDY_TIMING} }}\n',
        encoding="utf-8",
    )
    for cmd in (["init", str(work / "study.toml"), "--out", str(dest)], ["run", str(dest)]):
        subprocess.run([sys.executable, "-m", "exo_cli", "study", *cmd], check=True, cwd=out, capture_output=True)
    # the operator's answers, as a rig run appends them (the simulated run asks none)
    from exo_cli.study.folder import DECISION_COLUMNS

    lines = ["\t".join(DECISION_COLUMNS)]
    lines += [f"2026-12-22T00:00:0{i}Z\tP0{1 + i // 2}:1:{i % 2}\tP0{1 + i // 2}\tready\t" for i in range(4)]
    (dest / "decisions.tsv").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _make_sweep(out: Path, dest: Path) -> None:
    import re

    text = (ROOT / "protocols" / "stoop-8s.toml").read_text(encoding="utf-8")
    for key, value in {"cycles": "1", "flexion_s": "1.0", "extension_s": "1.0", "lead_in_s": "0.6", "tare_s": "0.1",
                       "ramp_s": "0.3", "lead_out_s": "0.2", "damping_n_s_per_rad": "5.0"}.items():  # fmt: skip
        text = re.sub(rf"(?m)^{key}\s*=\s*[^#\n]*", f"{key} = {value}", text, count=1)
    (out / "tiny.toml").write_text(text, encoding="utf-8")
    spec = out / "sweep_spec.toml"
    spec.write_text(
        'name = "fuzz"\nprotocol = "tiny.toml"\nsubjects = ["S1"]\nseeds = [0]\nbatch_size = 8\n'
        'metrics = ["tracking.rmse_n", "hysteresis.loop_area_an_mean", "complete_cycles"]\n'
        '[[parameters]]\npath = "plant.cable.mu"\nvalues = [0.05, 0.1, 0.2]\n',
        encoding="utf-8",
    )
    subprocess.run(
        [sys.executable, "-m", "exo_cli", "sweep", str(spec), "--out", str(dest)],
        check=True,
        cwd=out,
        capture_output=True,
    )


# --- mutations ----------------------------------------------------------------------------------

BAD_VALUES = [np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0, 1e13]
DTYPES = ["int8", "int16", "int64", "uint8", "float16", "float32", "complex128", "bool", "S8", "str", "compound"]
TEXT_TOKENS = [
    "abc",
    "nan",
    "inf",
    "-inf",
    "1e400",
    "",
    "0x1F",
    "1,5",
    '"',
    "\x00",
    "9" * 400,
    "[[[[",
    "-",
    "1e-400",
    "é",
]
ROOT_ATTRS = [
    "schema",
    "status",
    "rate_hz",
    "control_mode",
    "config_json",
    "protocol_toml",
    "subject",
    "load_kg",
    "plant",
    "seed",
]
ATTR_VALUES: list[Any] = ["", "garbage", "exo-trial/2", "running", "aborted", "{", '{"controller": 5}', np.nan, np.inf, -1.0, 0.0, 1e300,  # noqa: E501
                          b"\xff\xfe", np.arange(3), "x" * 100_000, 7]  # fmt: skip

frac = st.floats(0.0, 1.0, allow_nan=False)
h5_op = st.one_of(
    st.tuples(st.just("declare"), st.integers(0, 10**6), st.integers(4, 12), frac),
    st.tuples(st.just("shape"), st.integers(0, 10**6), st.sampled_from(["short", "long", "empty", "2d", "scalar"]), frac),  # noqa: E501
    st.tuples(st.just("dtype"), st.integers(0, 10**6), st.sampled_from(DTYPES)),
    st.tuples(st.just("layout"), st.integers(0, 10**6), st.sampled_from(["contiguous", "chunk1", "chunk7", "gzip", "shuffle", "fletcher", "compact"])),  # noqa: E501
    st.tuples(st.just("values"), st.integers(0, 10**6), st.sampled_from(BAD_VALUES), frac, frac),
    st.tuples(st.just("attr"), st.sampled_from(ROOT_ATTRS), st.sampled_from(range(len(ATTR_VALUES)))),
    st.tuples(st.just("attr_delete"), st.sampled_from(ROOT_ATTRS)),
    st.tuples(st.just("delete"), st.integers(0, 10**6)),
    st.tuples(st.just("text"), st.integers(0, 10**6)),
    st.tuples(st.just("cycle"), st.sampled_from(["minus1", "reverse", "random", "huge", "zero", "shuffle", "float"])),
    st.tuples(st.just("events"), st.sampled_from(["float", "fields", "huge", "2d"])),
)  # fmt: skip
byte_op = st.one_of(
    st.tuples(st.just("truncate"), frac),
    st.tuples(st.just("flip"), st.lists(frac, min_size=1, max_size=8)),
    st.tuples(st.just("zero"), frac, st.integers(1, 4096)),
)
h5_plan = st.tuples(st.lists(h5_op, min_size=1, max_size=3), st.lists(byte_op, max_size=1))


def _walk(f: Any) -> list[str]:
    import h5py

    names: list[str] = []
    f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
    return sorted(names)


def _recreate(f: Any, name: str, data: Any, **kw: Any) -> None:
    attrs = dict(f[name].attrs) if name in f else {}
    if name in f:
        del f[name]
    ds = f.create_dataset(name, data=data, **kw)
    for k, v in attrs.items():
        with contextlib.suppress(Exception):
            ds.attrs[k] = v


#: a mutation that reads a dataset (to reshape, retype, rewrite it) skips one larger than this: an
#: earlier op of the plan declared it (10^12 values), and reading it would grow the campaign's own
#: process by up to the address-space limit (the parent held 1.3 GB after one such op, and kept 0.5)
MUTATE_MAX_ELEMENTS = 10**7


def apply_h5(path: Path, plan: Any) -> None:
    import h5py

    ops, bops = plan
    with h5py.File(path, "r+") as f:
        for op in ops:
            names = _walk(f)
            if not names:
                break
            kind = op[0]
            name = names[op[1] % len(names)] if isinstance(op[1], int) else ""
            reads = name if kind in ("declare", "shape", "dtype", "layout", "values", "text") else ""
            if kind == "cycle":
                reads = "signals/cycle" if "signals/cycle" in f else ""
            if reads and f[reads].size > MUTATE_MAX_ELEMENTS:
                continue  # declared huge by an earlier op: reading it here would be this process's memory
            if kind == "declare":
                ds = f[name]
                written = int(op[3] * (ds.shape[0] if ds.ndim else 1))
                data = ds[()] if ds.ndim == 1 else np.zeros(1)
                n = 10 ** op[2]
                attrs = dict(ds.attrs)
                del f[name]
                new = f.create_dataset(name, shape=(n,), maxshape=(None,), chunks=(4096,), dtype=data.dtype)
                new[: min(written, data.size)] = data[: min(written, data.size)]
                for k, v in attrs.items():
                    new.attrs[k] = v
            elif kind == "shape":
                data = f[name][()]
                flat = np.atleast_1d(data)
                n = flat.shape[0]
                data = {
                    "short": flat[: int(n * op[3])],
                    "long": np.concatenate([flat, flat[: max(1, int(n * op[3]))]]) if n else flat,
                    "empty": flat[:0],
                    "2d": np.stack([flat, flat], axis=1) if flat.ndim == 1 else flat,
                    "scalar": flat[0] if n else 0,
                }[op[2]]
                _recreate(f, name, data)
            elif kind == "dtype":
                data = f[name][()]
                if op[2] == "compound":
                    n = np.atleast_1d(data).shape[0]
                    _recreate(f, name, np.zeros(n, dtype=[("a", "f8"), ("b", "i4")]))
                elif op[2] in ("S8", "str"):
                    texts = (
                        np.char.mod("%.3f", np.atleast_1d(data).astype(np.float64, copy=False))
                        if np.atleast_1d(data).dtype.kind in "biuf"
                        else np.atleast_1d(data).astype(str)
                    )
                    arr = texts.astype("S8") if op[2] == "S8" else texts.astype(object)
                    _recreate(f, name, arr, dtype=h5py.string_dtype() if op[2] == "str" else None)
                else:
                    with np.errstate(all="ignore"), warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        with contextlib.suppress(TypeError, ValueError):
                            _recreate(f, name, np.asarray(data).astype(op[2]))
            elif kind == "layout":
                data = f[name][()]
                if np.ndim(data) == 0:
                    continue
                kw = {
                    "contiguous": {},
                    "chunk1": {"chunks": (1, *data.shape[1:])},
                    "chunk7": {"chunks": (7, *data.shape[1:]), "maxshape": (None, *data.shape[1:])},
                    "gzip": {"compression": "gzip", "compression_opts": 9},
                    "shuffle": {"shuffle": True, "compression": "gzip"},
                    "fletcher": {"fletcher32": True},
                    "compact": {},
                }[op[2]]
                if op[2] == "chunk1" and data.shape[0] > 20000:
                    kw = {"chunks": (64, *data.shape[1:])}
                if op[2] == "compact":
                    data = data[:1000]
                with contextlib.suppress(TypeError, ValueError):
                    _recreate(f, name, data, **kw)
            elif kind == "values":
                ds = f[name]
                if ds.ndim != 1 or ds.dtype.kind not in "f" or ds.shape[0] == 0:
                    continue
                n = ds.shape[0]
                a = int(op[3] * n)
                b = min(n, a + max(1, int(op[4] * n * 0.5)))
                data = ds[()]
                data[a:b] = op[2]
                ds[()] = data
            elif kind == "attr":
                with contextlib.suppress(Exception):
                    f.attrs[op[1]] = ATTR_VALUES[op[2]]
            elif kind == "attr_delete":
                if op[1] in f.attrs:
                    del f.attrs[op[1]]
            elif kind == "delete":
                del f[name]
            elif kind == "text":
                data = np.atleast_1d(f[name][()])
                if data.dtype.kind in "biuf":
                    _recreate(
                        f, name, np.char.mod("%g", data.astype(np.float64)).astype(object), dtype=h5py.string_dtype()
                    )
            elif kind == "cycle":
                if "signals/cycle" not in f:
                    continue
                c = f["signals/cycle"][()]
                rng = np.random.default_rng(len(c))
                c = {
                    "minus1": np.full_like(c, -1),
                    "reverse": c[::-1].copy(),
                    "random": rng.integers(-5, 10, c.size).astype(c.dtype),
                    "huge": np.where(c >= 0, 2**30 + c, c).astype(np.int64),
                    "zero": np.zeros_like(c),
                    "shuffle": rng.permutation(c),
                    "float": np.where(c >= 0, c + 0.5, np.nan),
                }[op[1]]
                _recreate(f, "signals/cycle", c)
            elif kind == "events":
                if op[1] == "float":
                    _recreate(f, "events", np.arange(5.0))
                elif op[1] == "fields":
                    _recreate(f, "events", np.zeros(3, dtype=[("time", "S4"), ("tick", "f8"), ("kind", "i4")]))
                elif op[1] == "2d":
                    _recreate(f, "events", np.zeros((3, 3)))
                else:
                    if "events" in f:
                        del f["events"]
                    dt = np.dtype(
                        [
                            ("time", "f8"),
                            ("tick", "i8"),
                            ("kind", h5py.string_dtype()),
                            ("message", h5py.string_dtype()),
                        ]
                    )
                    f.create_dataset("events", shape=(10**10,), maxshape=(None,), chunks=(1024,), dtype=dt)
    apply_bytes(path, bops)


def apply_bytes(path: Path, bops: Any) -> None:
    if not bops:
        return
    data = bytearray(path.read_bytes())
    for op in bops:
        if not data:
            break
        if op[0] == "truncate":
            data = data[: int(op[1] * len(data))]
        elif op[0] == "flip":
            for x in op[1]:
                i = min(len(data) - 1, int(x * len(data)))
                data[i] ^= 0xFF
        elif op[0] == "zero":
            i = min(len(data) - 1, int(op[1] * len(data)))
            data[i : i + op[2]] = bytes(len(data[i : i + op[2]]))
    path.write_bytes(bytes(data))


text_op = st.one_of(
    st.tuples(st.just("token"), frac, st.sampled_from(TEXT_TOKENS)),
    st.tuples(st.just("delete_line"), frac),
    st.tuples(st.just("dup_line"), frac, st.integers(2, 50)),
    st.tuples(st.just("truncate"), frac),
    st.tuples(st.just("binary"), frac, st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("nest"), st.integers(10, 5000)),
    st.tuples(st.just("long_line"), st.integers(1000, 200_000)),
    st.tuples(st.just("delimiter"), st.sampled_from([";", "\t", " ", "|"])),
)
text_plan = st.lists(text_op, min_size=1, max_size=4)


def apply_text(path: Path, plan: Any, toml: bool) -> None:
    raw = path.read_bytes()
    for op in plan:
        text = raw.decode("utf-8", "replace")
        lines = text.split("\n")
        kind = op[0]
        if kind == "token":
            # a number (a CSV cell, a TOML value) replaced by something else
            import re

            spots = [m.span() for m in re.finditer(r"-?\d+(\.\d+)?(e-?\d+)?", text)]
            if spots:
                a, b = spots[min(len(spots) - 1, int(op[1] * len(spots)))]
                text = text[:a] + op[2] + text[b:]
        elif kind == "delete_line" and lines:
            del lines[min(len(lines) - 1, int(op[1] * len(lines)))]
            text = "\n".join(lines)
        elif kind == "dup_line" and lines:
            i = min(len(lines) - 1, int(op[1] * len(lines)))
            lines[i:i] = [lines[i]] * op[2]
            text = "\n".join(lines)
        elif kind == "truncate":
            text = text[: int(op[1] * len(text))]
        elif kind == "binary":
            i = int(op[1] * len(raw))
            raw = raw[:i] + op[2] + raw[i:]
            continue
        elif kind == "nest":
            text += ("\nnested = " + "[" * op[1] + "]" * op[1] + "\n") if toml else ("\n" + "," * op[1] + "\n")
        elif kind == "long_line":
            text += ('\nlong = "' + "x" * op[1] + '"\n') if toml else ("\n" + "1" * op[1] + "\n")
        elif kind == "delimiter" and not toml:
            text = text.replace(",", op[1])
        raw = text.encode("utf-8", "surrogateescape")
    path.write_bytes(raw)


mat_op = st.one_of(
    st.tuples(st.just("shape"), st.integers(0, 100), st.sampled_from(["2d", "row", "empty", "scalar", "3d", "short"])),
    st.tuples(st.just("dtype"), st.integers(0, 100), st.sampled_from(["complex", "int8", "bool", "string", "cell", "struct", "object"])),  # noqa: E501
    st.tuples(st.just("values"), st.integers(0, 100), st.sampled_from(BAD_VALUES), frac, frac),
    st.tuples(st.just("delete"), st.integers(0, 100)),
    st.tuples(st.just("compress"), st.booleans()),
)  # fmt: skip
mat_plan = st.tuples(st.lists(mat_op, min_size=1, max_size=3), st.lists(byte_op, max_size=2))


def _mat_variables(op_list: Any, variables: dict[str, Any]) -> tuple[dict[str, Any], bool]:
    v: dict[str, Any] = {k: np.array(x, copy=True) for k, x in variables.items()}
    compress = True
    for op in op_list:
        names = sorted(v)
        if not names:
            break
        if op[0] == "compress":
            compress = op[1]
            continue
        name = names[op[1] % len(names)]
        x = np.asarray(v[name])
        if op[0] == "shape":
            flat = x.ravel()
            v[name] = {
                "2d": np.stack([flat, flat]),
                "row": flat[None, :],
                "empty": flat[:0],
                "scalar": flat[:1].reshape(()),
                "3d": np.stack([flat[:10]] * 2)[None] if flat.size else flat,
                "short": flat[: flat.size // 3],
            }[op[2]]
        elif op[0] == "dtype":
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                v[name] = {
                    "complex": x.astype(np.complex128) if x.dtype.kind in "biuf" else x,
                    "int8": x.astype(np.int8) if x.dtype.kind in "biuf" else x,
                    "bool": x.astype(bool) if x.dtype.kind in "biuf" else x,
                    "string": "not a signal",
                    "cell": np.array([x, "a"], dtype=object),
                    "struct": {"a": x, "b": "text"},
                    "object": np.array([None, 1], dtype=object),
                }[op[2]]
        elif op[0] == "values" and x.dtype.kind == "f" and x.size:
            x = x.copy()
            a = int(op[3] * x.size)
            x.flat[a : a + max(1, int(op[4] * x.size * 0.5))] = op[2]
            v[name] = x
        elif op[0] == "delete":
            del v[name]
    return v, compress


xdf_op = st.one_of(
    st.tuples(st.just("channels"), st.sampled_from([0, 1, 3, 1000, 10**6, 2**31])),
    st.tuples(st.just("samples"), st.sampled_from([0, 1, 99, 101, 10**4, 10**8, 2**40])),
    st.tuples(st.just("format"), st.sampled_from(["float32", "int16", "string", "int64", "bogus", "double64"])),
    st.tuples(st.just("values"), st.sampled_from(BAD_VALUES), frac, frac),
    st.tuples(st.just("stamps"), st.sampled_from(BAD_VALUES), frac),
    st.tuples(st.just("source"), st.sampled_from(["", "exo-trial-own", "x" * 10_000])),
    st.tuples(st.just("labels"), st.sampled_from([[], ["a"], ["time", "force"], ["EMG1"] * 5])),
    st.tuples(st.just("markers"), st.sampled_from([[], ["\x00"], ["x" * 5000]])),
)
xdf_plan = st.tuples(st.lists(xdf_op, min_size=1, max_size=3), st.lists(byte_op, max_size=2))


def apply_xdf(path: Path, plan: Any) -> None:
    ops, bops = plan
    xp = seed_xdf_plan(np.zeros(1))
    for op in ops:
        if op[0] == "channels":
            xp.declared_channels = op[1]
        elif op[0] == "samples":
            xp.declared_samples = op[1]
        elif op[0] == "format":
            xp.fmt = op[1]
            if op[1] == "string":
                xp.values = np.char.mod("%.3f", xp.values)
        elif op[0] == "values" and xp.values.dtype.kind == "f":
            n = xp.values.shape[0]
            a = int(op[2] * n)
            xp.values[a : a + max(1, int(op[3] * n))] = op[1]
        elif op[0] == "stamps":
            xp.stamps[int(op[2] * (len(xp.stamps) - 1))] = op[1]
        elif op[0] == "source":
            xp.source_id = op[1]
        elif op[0] == "labels":
            xp.labels = list(op[1])
        elif op[0] == "markers":
            xp.markers = list(op[1])
    try:
        path.write_bytes(xp.bytes())
    except (struct.error, OverflowError, ValueError):
        path.write_bytes(seed_xdf_plan(np.zeros(1)).bytes())
    apply_bytes(path, bops)


sweep_op = st.one_of(
    st.tuples(st.just("column_text"), st.integers(0, 100)),
    st.tuples(st.just("values"), st.integers(0, 100), st.sampled_from(BAD_VALUES)),
    st.tuples(st.just("drop"), st.integers(0, 100)),
    st.tuples(st.just("meta"), st.sampled_from(["drop", "garbage", "schema", "list", "params"])),
    st.tuples(st.just("rows"), st.sampled_from([0, 1, 1000])),
)
sweep_plan = st.tuples(st.lists(sweep_op, min_size=1, max_size=3), st.lists(byte_op, max_size=1))


def apply_sweep(path: Path, plan: Any) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    ops, bops = plan
    table = pq.read_table(path)
    meta = dict(table.schema.metadata or {})
    for op in ops:
        names = table.column_names
        if not names:
            break
        if op[0] == "column_text":
            name = names[op[1] % len(names)]
            col = table[name].to_pandas().astype(str)
            table = table.set_column(names.index(name), name, pa.array(col))
        elif op[0] == "values":
            name = names[op[1] % len(names)]
            if pa.types.is_floating(table[name].type):
                arr = np.asarray(table[name].to_numpy(zero_copy_only=False), dtype=np.float64).copy()
                arr[: max(1, arr.size // 2)] = op[2]
                table = table.set_column(names.index(name), name, pa.array(arr))
        elif op[0] == "drop":
            table = table.remove_column(op[1] % len(names))
        elif op[0] == "meta":
            doc = json.loads(meta.get(b"exo_sweep", b"{}"))
            if op[1] == "drop":
                meta.pop(b"exo_sweep", None)
            elif op[1] == "garbage":
                meta[b"exo_sweep"] = b"{not json"
            elif op[1] == "schema":
                doc["schema"] = 5
                meta[b"exo_sweep"] = json.dumps(doc).encode()
            elif op[1] == "list":
                meta[b"exo_sweep"] = b"[1, 2]"
            else:
                doc["parameters"] = [{"name": 3}, "x", None]
                doc["metrics"] = {"a": 1}
                meta[b"exo_sweep"] = json.dumps(doc).encode()
        elif op[0] == "rows":
            table = (
                table.slice(0, op[1])
                if op[1] <= table.num_rows
                else pa.concat_tables([table] * (op[1] // max(1, table.num_rows)))
            )
    table = table.replace_schema_metadata(meta)
    pq.write_table(table, path)
    apply_bytes(path, bops)


#: the study folder's text files (what `exo study status` and `analyze` read, or rewrite
#: after comparing: scans.tsv), the TOML ones parsed as TOML
STUDY_TEXT = (
    "study.toml",
    "protocols/stoop-8s.toml",
    "dataset_description.json",
    "decisions.tsv",
    "plan.tsv",
    "participants.tsv",
    "sub-P01/ses-1/sub-P01_ses-1_scans.tsv",
)
#: the root attributes the study's folder scan reads from every trial file
STUDY_ATTRS = ["study", "study_uid", "study_row", "condition", "run", "status", "abort_reason", "plant", "subject"]
study_op = st.one_of(
    st.tuples(st.just("text"), st.sampled_from(STUDY_TEXT), text_plan),
    st.tuples(st.just("trial"), st.integers(0, 3), h5_plan),
    st.tuples(st.just("attr"), st.integers(0, 3), st.sampled_from(STUDY_ATTRS), st.sampled_from(range(len(ATTR_VALUES)))),  # noqa: E501
    st.tuples(st.just("attr_delete"), st.integers(0, 3), st.sampled_from(STUDY_ATTRS)),
    st.tuples(st.just("file"), st.integers(0, 3), st.sampled_from(["delete", "empty", "stray", "rename", "text", "dir"])),  # noqa: E501
)  # fmt: skip
study_plan = st.lists(study_op, min_size=1, max_size=2)


def _study_trials(root: Path) -> list[Path]:
    return sorted(root.glob("sub-*/ses-*/*_exo.h5"))


def apply_study(root: Path, plan: Any) -> None:
    """Mutate a copy of the seed study folder: one of its text files (the text mutations of
    plant and CSV files), one of its trial files (the trial mutations, or the study attributes
    its scan reads), or the folder itself (a trial file deleted, emptied, renamed, or a stray
    file where trial files belong)."""
    import h5py

    for op in plan:
        trials = _study_trials(root)
        if op[0] == "text":
            path = root / op[1]
            if path.exists():
                apply_text(path, op[2], toml=path.suffix == ".toml")
            continue
        if not trials:
            continue
        trial = trials[op[1] % len(trials)]
        if op[0] == "trial":
            apply_h5(trial, op[2])
        elif op[0] == "attr":
            with h5py.File(trial, "r+") as f, contextlib.suppress(Exception):
                f.attrs[op[2]] = ATTR_VALUES[op[3]]
        elif op[0] == "attr_delete":
            with h5py.File(trial, "r+") as f:
                if op[2] in f.attrs:
                    del f.attrs[op[2]]
        else:  # "file"
            kind = op[2]
            if kind == "delete":
                trial.unlink()
            elif kind == "empty":
                trial.write_bytes(b"")
            elif kind == "stray":
                (trial.parent / "notes.h5").write_bytes(trial.read_bytes()[:4096])
            elif kind == "rename":
                trial.rename(trial.with_name(trial.name.replace("_run-1_", "_run-7_")))
            elif kind == "text":
                trial.write_text("not an HDF5 file\n", encoding="utf-8")
            elif kind == "dir":
                trial.unlink()
                trial.mkdir()


# --- the readers --------------------------------------------------------------------------------


def read_trial(path: Path, ctx: dict[str, Path]) -> None:
    from exo_cli.analysis.report import analyze_files
    from exo_cli.errors import ExoError
    from exo_cli.trial.reader import TrialFileWarning, load_trial

    doc = analyze_files([path])
    json.dumps(doc, allow_nan=False)  # what `exo analyze --json` prints
    for problem in doc["problems"]:  # the CLI prints each as one line
        if "\n" in problem["reason"].strip():
            raise RuntimeError(f"a problem of more than one line: {problem['reason']!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TrialFileWarning)
        load_trial(path, channels=None, truth=True)  # every dataset (inspect, export)
    if doc["problems"]:
        raise ExoError(doc["problems"][0]["reason"])


def read_plant(path: Path, ctx: dict[str, Path]) -> None:
    from exo_cli.twin.plantfile import load_plant_file

    load_plant_file(path)


def read_import(path: Path, ctx: dict[str, Path]) -> None:
    from exo_cli.io.importer import import_recording

    out = path.with_suffix(".imported.h5")
    try:
        import_recording(path, ctx["map"], out, force=True)
    finally:
        out.unlink(missing_ok=True)


def read_xdf(path: Path, ctx: dict[str, Path]) -> None:
    from exo_cli.analysis.xdf import xdf_on_trial_time

    xdf_on_trial_time(path, ctx["trial"])


def read_sweep_table(path: Path, ctx: dict[str, Path]) -> None:
    from exo_cli.sweep.results import read_sweep
    from exo_cli.sweep.summary import summarize

    json.dumps(summarize(read_sweep(path)), allow_nan=False)


def read_study(path: Path, ctx: dict[str, Path]) -> None:
    """What ``exo study status`` (text and --json) and ``exo study analyze`` (with its
    figures) run on the folder."""
    from exo_cli.study.analysis import analyze_study, report_md, stats_table
    from exo_cli.study.status import status_doc, status_text

    doc = status_doc(path)
    json.dumps(doc, allow_nan=False)
    status_text(doc)
    out = path.parent / f"{path.name}-results"
    shutil.rmtree(out, ignore_errors=True)
    try:
        an = analyze_study(path, out, figures=True)
        stats_table(an.doc)
        report_md(an.doc)
        json.loads((out / "report.json").read_text(encoding="utf-8"))
    finally:
        shutil.rmtree(out, ignore_errors=True)


@dataclass
class Reader:
    strategy: Any
    mutate: Callable[[Path, Any, dict[str, Path]], None]
    read: Callable[[Path, dict[str, Path]], None]
    suffix: str  #: "" for a folder (the study)
    examples: int = 25  #: hypothesis examples a round (a study case reads 4 trial files and draws figures)


def _mutate_mat5(path: Path, plan: Any, ctx: dict[str, Path]) -> None:
    import scipy.io

    ops, bops = plan
    v, compress = _mat_variables(ops, ctx["variables"])  # type: ignore[arg-type]
    try:
        scipy.io.savemat(path, v, do_compression=compress)
    except Exception:
        shutil.copy(ctx["file"], path)
    apply_bytes(path, bops)


def _mutate_mat73(path: Path, plan: Any, ctx: dict[str, Path]) -> None:
    """Variables as for MAT v5, written as v7.3; then HDF5-level damage as for trial files."""
    from exo_cli.io.mat73 import write_mat73

    (ops, bops), h5ops = plan
    v, _ = _mat_variables(ops, ctx["variables"])  # type: ignore[arg-type]
    path.unlink(missing_ok=True)
    try:
        write_mat73(path, v)
    except Exception:
        shutil.copy(ctx["file"], path)
    if h5ops:
        apply_h5(path, (h5ops, []))
    apply_bytes(path, bops)


READER_TABLE: dict[str, Reader] = {
    "trial": Reader(h5_plan, lambda p, plan, ctx: apply_h5(p, plan), read_trial, ".h5"),
    "plant": Reader(text_plan, lambda p, plan, ctx: apply_text(p, plan, toml=True), read_plant, ".toml"),
    "csv": Reader(text_plan, lambda p, plan, ctx: apply_text(p, plan, toml=False), read_import, ".csv"),
    "mat5": Reader(mat_plan, _mutate_mat5, read_import, ".mat"),
    "mat73": Reader(st.tuples(mat_plan, st.lists(h5_op, max_size=2)), _mutate_mat73, read_import, ".mat"),
    "xdf": Reader(xdf_plan, lambda p, plan, ctx: apply_xdf(p, plan), read_xdf, ".xdf"),
    "sweep": Reader(sweep_plan, lambda p, plan, ctx: apply_sweep(p, plan), read_sweep_table, ".parquet"),
    "study": Reader(study_plan, lambda p, plan, ctx: apply_study(p, plan), read_study, "", examples=4),
}  # fmt: skip


# --- one case -----------------------------------------------------------------------------------


class CaseTimeoutError(Exception):
    pass


@dataclass
class Finding:
    reader: str
    kind: str  # traceback, warning, logged-traceback, timeout, mutation-error
    detail: str
    plan: str
    file: str = ""


@dataclass
class Tally:
    cases: Counter[str] = field(default_factory=Counter)
    ok: Counter[str] = field(default_factory=Counter)
    refused: Counter[str] = field(default_factory=Counter)
    findings: list[Finding] = field(default_factory=list)
    #: the campaign process's own resident memory (kB): at the start, and its growth per reader's rounds
    rss_start_kb: int = 0
    rss_growth_kb: Counter[str] = field(default_factory=Counter)
    rss_end_kb: int = 0


def rss_kb() -> int:
    """This process's resident memory now (kB), from /proc/self/statm (0 where there is none)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024
    except (OSError, ValueError, IndexError):
        return 0


def run_case(reader: str, path: Path, ctx: dict[str, Any], timeout_s: float) -> tuple[str, str]:
    """("ok" | "refused" | finding kind, detail)."""
    from exo_cli.errors import ExoError
    from exo_cli.trial.reader import TrialFileWarning

    err = io.StringIO()
    outcome, detail = "ok", ""

    def alarm(signum: int, frame: Any) -> None:
        raise CaseTimeoutError()

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    # a case stuck in C code (where the alarm cannot interrupt it) shows where before it is killed
    faulthandler.dump_traceback_later(2 * timeout_s, exit=True, file=sys.__stderr__)
    try:
        with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stderr(err):
            warnings.simplefilter("always")
            try:
                READER_TABLE[reader].read(path, ctx)
            except ExoError as e:
                outcome, detail = "refused", str(e)
                if "\n" in str(e).strip():
                    outcome, detail = "traceback", f"a refusal of more than one line: {e!r}"
            except CaseTimeoutError:
                outcome, detail = "timeout", f"longer than {timeout_s} s"
            except Exception:
                outcome, detail = "traceback", traceback.format_exc(limit=12)
    finally:
        faulthandler.cancel_dump_traceback_later()
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    real = [w for w in caught if not issubclass(w.category, TrialFileWarning)]
    if outcome in ("ok", "refused") and real:
        w = real[0]
        outcome, detail = "warning", f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})"
    if outcome in ("ok", "refused") and "Traceback" in err.getvalue():
        outcome, detail = "logged-traceback", err.getvalue()[-2000:]
    return outcome, detail


def run_isolated(reader: str, path: Path, ctx: dict[str, Any], timeout_s: float) -> tuple[str, str]:
    """:func:`run_case` in a forked child: a reader stuck in C code (the HDF5 library on some
    damaged files) is a ``hang`` and a reader killed by a signal a ``signal`` finding, and
    neither stops the campaign."""
    import select

    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: run the case, send the outcome, leave without cleanup
        os.close(r)
        code = 0
        try:
            data = json.dumps(run_case(reader, path, ctx, timeout_s)).encode()
            view = memoryview(data)
            while view:
                view = view[os.write(w, view) :]
        except BaseException:
            code = 3
        os._exit(code)
    os.close(w)
    chunks: list[bytes] = []
    deadline = time.monotonic() + 2 * timeout_s + 5
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return "hang", f"no answer after {2 * timeout_s + 5:.0f} s (stuck in C code)"
            ready, _, _ = select.select([r], [], [], min(left, 1.0))
            if ready:
                part = os.read(r, 1 << 16)
                if not part:
                    break
                chunks.append(part)
    finally:
        os.close(r)
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        return "signal", f"the reader was killed by signal {os.WTERMSIG(status)}"
    if not chunks:
        code = os.waitstatus_to_exitcode(status)
        if code == 1:  # faulthandler's exit after 2 x timeout: stuck in C code; its stack is on stderr
            return "hang", f"stuck in C code for {2 * timeout_s:.0f} s (faulthandler's stack on stderr)"
        return "traceback", f"the case's process ended with status {code} and no outcome"
    outcome, detail = json.loads(b"".join(chunks))
    return str(outcome), str(detail)


def campaign(
    seeds: dict[str, dict[str, Path]],
    readers: list[str],
    seconds: float,
    work: Path,
    findings_dir: Path,
    keep_trials: Path | None,
    timeout_s: float,
    base_seed: int,
    max_cases: int | None = None,
) -> Tally:
    """Round-robin over the readers, each its examples a round (25, a study 4), until the time
    is up; with ``max_cases`` one round of about that many cases in the same proportions."""
    import pandas as pd

    tally = Tally(rss_start_kb=rss_kb())
    ctxs: dict[str, dict[str, Any]] = {r: dict(seeds[r]) for r in readers}
    for r in ("mat5", "mat73"):
        if r in ctxs:
            frame = pd.read_csv(seeds["csv"]["file"], comment="#")
            ctxs[r]["variables"] = {c: frame[c].to_numpy(dtype=np.float64) for c in frame.columns}
    if "study" in ctxs:  # imported once here, not in every forked case (pingouin, statsmodels, matplotlib)
        import pingouin  # noqa: F401
        import statsmodels.formula.api  # noqa: F401

        import exo_cli.emg.report
        import exo_cli.study.analysis
        import exo_cli.study.status  # noqa: F401
        from exo_cli.study.figures import _plt

        _plt()
    nominal = sum(READER_TABLE[r].examples for r in readers)  # the cases of one round
    end = time.monotonic() + seconds
    round_no = 0
    kept = 0

    def run_round(reader: str, spec: Reader, ctx: dict[str, Any], round_seed: int, max_cases: int | None) -> None:
        @seed(round_seed)
        @settings(
            max_examples=spec.examples if max_cases is None else max(1, round(spec.examples * max_cases / nominal)),
            deadline=None,
            database=None,
            phases=[Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        @given(plan=spec.strategy)
        def one(plan: Any) -> None:
            nonlocal kept
            if time.monotonic() >= end:
                return
            case = work / f"case{spec.suffix}"
            if spec.suffix:
                case.unlink(missing_ok=True)
                shutil.copy(ctx["file"], case)
            else:  # a folder
                shutil.rmtree(case, ignore_errors=True)
                shutil.copytree(ctx["file"], case)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    spec.mutate(case, plan, ctx)
            except Exception:
                return  # a plan that this seed cannot take: not a case
            tally.cases[reader] += 1
            outcome, detail = run_isolated(reader, case, ctx, timeout_s)
            if outcome == "ok":
                tally.ok[reader] += 1
            elif outcome == "refused":
                tally.refused[reader] += 1
            else:
                k = len(tally.findings)
                keep = findings_dir / f"{reader}-{k}{spec.suffix}"
                findings_dir.mkdir(parents=True, exist_ok=True)
                if spec.suffix:
                    shutil.copy(case, keep)
                else:
                    shutil.copytree(case, keep, symlinks=True)
                tally.findings.append(Finding(reader, outcome, detail, repr(plan)[:2000], str(keep)))
            if reader == "trial" and keep_trials is not None and kept < 400 and tally.cases[reader] % 5 == 0:
                keep_trials.mkdir(parents=True, exist_ok=True)
                shutil.copy(case, keep_trials / f"fuzzed-{kept:03d}.h5")
                kept += 1

        one()

    while time.monotonic() < end and (max_cases is None or sum(tally.cases.values()) < max_cases):
        for reader in readers:
            if time.monotonic() >= end:
                break
            spec = READER_TABLE[reader]
            ctx = ctxs[reader]

            before = rss_kb()
            run_round(reader, spec, ctx, base_seed * 100_003 + round_no * 17 + READERS.index(reader), max_cases)
            tally.rss_growth_kb[reader] += rss_kb() - before
        round_no += 1
    tally.rss_end_kb = rss_kb()
    return tally


# --- peak memory --------------------------------------------------------------------------------


#: a small process that runs the command and reports its ru_maxrss: a child exec'd straight from
#: this (large) process starts from this process's high-water RSS (Linux keeps the old mm's peak
#: across exec, and posix_spawn shares the mm until exec), so every file would read the same
_MEASURE = (
    "import os, sys\n"
    "pid = os.fork()\n"
    "if pid == 0:\n"
    "    fd = os.open(os.devnull, os.O_WRONLY); os.dup2(fd, 1); os.dup2(fd, 2)\n"
    "    os.execv(sys.argv[1], sys.argv[1:])\n"
    "_, status, usage = os.wait4(pid, 0)\n"
    "print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)\n"
)


def peak_rss_kb(args: list[str]) -> tuple[int, int]:
    """(exit status, peak resident memory in kB) of a command (``os.wait4``'s ru_maxrss, taken
    by a small intermediate process: see :data:`_MEASURE`)."""
    out = subprocess.run([sys.executable, "-S", "-c", _MEASURE, *args], capture_output=True, text=True, check=True)
    rc, kb = out.stdout.split()
    return int(rc), int(kb)


def memory(seed_file: Path, fuzzed: list[Path]) -> int:
    cmd = [sys.executable, "-m", "exo_cli", "analyze", "--json"]
    base = sorted(peak_rss_kb([*cmd, str(seed_file)])[1] for _ in range(3))[1]
    rows = []
    for p in fuzzed:
        rc, kb = peak_rss_kb([*cmd, str(p)])
        rows.append((kb / base, kb, rc, p))
    rows.sort(key=lambda r: -r[0])
    print(
        f"\npeak memory of `exo analyze --json` (ru_maxrss), valid seed {seed_file.name}: {base / 1024:.1f} MiB (median of 3)"  # noqa: E501
    )
    print(
        f"{len(rows)} fuzzed files; ratio to the valid file: max {rows[0][0]:.3f}, median {rows[len(rows) // 2][0]:.3f}"
    )
    exits = Counter(r[2] for r in rows)
    print("exit status of the fuzzed runs: " + ", ".join(f"{k}: {v}" for k, v in sorted(exits.items())))
    for ratio, kb, rc, p in rows[:5]:
        print(f"  {ratio:6.3f}  {kb / 1024:7.1f} MiB  exit {rc}  {p.name} ({p.stat().st_size} bytes)")
    return 0 if rows[0][0] <= 2.0 else 1


# --- main ---------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="time for the whole campaign (s)")
    ap.add_argument("--readers", default=",".join(READERS), help=f"comma-separated, of {', '.join(READERS)}")
    ap.add_argument("--out", type=Path, default=None, help="keep seeds, findings and fuzzed trials here")
    ap.add_argument("--seed", type=int, default=0, help="base seed of the hypothesis rounds")
    ap.add_argument("--case-timeout", type=float, default=30.0, help="a case longer than this is a finding (s)")
    ap.add_argument("--memory", type=int, default=0, help="then measure exo analyze's peak memory on N fuzzed trials")
    ap.add_argument("--memory-limit-gb", type=float, default=6.0, help="address-space limit of this process")
    a = ap.parse_args(argv)
    readers = [r.strip() for r in a.readers.split(",") if r.strip()]
    unknown = set(readers) - set(READERS)
    if unknown:
        ap.error(f"unknown reader(s): {', '.join(sorted(unknown))}")
    with contextlib.suppress(ValueError, OSError):  # a runaway allocation is a MemoryError, not the OOM killer
        import resource

        limit = int(a.memory_limit_gb * (1 << 30))
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    out = a.out or Path(tempfile.mkdtemp(prefix="fuzz-readers-"))
    seeds = make_seeds(out / "seeds", readers)
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    # the seeds themselves must read cleanly
    for r in readers:
        outcome, detail = run_case(r, seeds[r]["file"], seeds[r], a.case_timeout)
        if outcome != "ok":
            print(f"seed of {r} does not read cleanly: {outcome}: {detail}")
            return 2
    keep = out / "fuzzed-trials" if a.memory else None
    t0 = time.monotonic()
    tally = campaign(seeds, readers, a.seconds, work, out / "findings", keep, a.case_timeout, a.seed)
    took = time.monotonic() - t0
    print(f"fuzz_readers: {sum(tally.cases.values())} cases in {took:.0f} s (seed {a.seed}); files in {out}")
    print(f"{'reader':8} {'cases':>7} {'ok':>7} {'refused':>8} {'findings':>9}")
    by = Counter(f.reader for f in tally.findings)
    for r in readers:
        print(f"{r:8} {tally.cases[r]:7d} {tally.ok[r]:7d} {tally.refused[r]:8d} {by[r]:9d}")
    print(
        f"campaign process RSS: {tally.rss_start_kb / 1024:.0f} MiB at the start, {tally.rss_end_kb / 1024:.0f} MiB "
        "at the end; growth over each reader's rounds (MiB): "
        + ", ".join(f"{r} {tally.rss_growth_kb[r] / 1024:+.0f}" for r in readers)
    )
    kinds = Counter(f.kind for f in tally.findings)
    print("findings: " + (", ".join(f"{k} {v}" for k, v in sorted(kinds.items())) or "none"))
    seen: set[tuple[str, str]] = set()
    for f in tally.findings:
        head = f.detail.strip().splitlines()[-1][:200] if f.detail.strip() else ""
        if (f.reader, head) in seen:
            continue
        seen.add((f.reader, head))
        tail = "\n".join(line[:300] for line in f.detail[-3000:].splitlines())
        print(f"\n[{f.reader}] {f.kind}: {head}\n  file: {f.file}\n  plan: {f.plan[:400]}\n{tail}")
    status = 1 if tally.findings else 0
    if a.memory and keep is not None and keep.exists():
        resource_free()
        status |= memory(seeds["trial"]["file"], sorted(keep.glob("*.h5"))[: a.memory])
    return status


def resource_free() -> None:
    """Lift the address-space limit before the memory phase's subprocesses inherit it."""
    with contextlib.suppress(ValueError, OSError):
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))


if __name__ == "__main__":
    sys.exit(main())
