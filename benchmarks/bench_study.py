"""The rehearsal of issue 28, timed: a 3-condition study (off, half, full stiffness), N
simulated subjects (8), Williams design, 3 cycles per trial plus an MVC trial: ``exo study
init``, ``run``, ``analyze``, each as its own command. Prints each step's wall time, the total
against the 5-minute budget, the ratio of one study trial to one ``exo run-trial`` of the same
protocol measured in the same run (the in-process runner's overhead), and whether the EMG
reduction grows with stiffness in the group means.

    python benchmarks/bench_study.py [--subjects 8] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TRIAL = '"timing.cycles" = 3'
STUDY = f"""schema = "exo-study/1"
name = "rehearsal"
protocol = "stoop-8s.toml"
outcomes = ["emg.mean_pct_mvc", "tracking.rmse_n", "model.l5s1_compression_peak_n", "model.extensor_force_mean_n"]

[order]
design = "williams"
seed = 7
rest_s = 120.0

[mvc]
protocol = "mvc.toml"
set = {{ "timing.extension_s" = 5.0 }}

[[conditions]]
id = "off"
label = "device worn, transparent (minimum tension only)"
set = {{ "controller.impedance.stiffness_n" = 0.0, "controller.impedance.damping_n_s_per_rad" = 0.0, {TRIAL} }}

[[conditions]]
id = "half"
label = "half stiffness"
set = {{ "controller.impedance.stiffness_n" = 100.0, "controller.impedance.damping_n_s_per_rad" = 10.0, {TRIAL} }}

[[conditions]]
id = "full"
label = "the paper's eq. 14"
set = {{ {TRIAL} }}
"""


def _exo(*args: str, cwd: Path) -> tuple[float, str]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "exo_cli", *args], cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"exo {' '.join(args)} failed:\n{r.stderr}")
    return dt, r.stdout


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subjects", type=int, default=8)
    ap.add_argument("--keep", type=Path, default=None)
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-study-"))
    for name in ("stoop-8s.toml", "mvc.toml"):
        shutil.copy(REPO / "protocols" / name, work / name)
    (work / "study.toml").write_text(STUDY)
    t_init, _ = _exo("study", "init", "study.toml", "--out", "S", "--simulate-subjects", str(a.subjects), cwd=work)
    t_run, _ = _exo("study", "run", "S", cwd=work)
    t_an, table = _exo("study", "analyze", "S", "--out", "R", cwd=work)
    # baseline in the same run: one trial of the same protocol through exo run-trial
    t_one, _ = _exo(
        "run-trial", "stoop-8s.toml", "--subject", "S1", "--cycles", "3", "--out", "one", "-q", "--no-stream", cwd=work
    )
    trials = a.subjects * 4
    total = t_init + t_run + t_an
    print(
        f"init {t_init:.1f} s, run {t_run:.1f} s ({trials} trials: {t_run / trials:.2f} s each), analyze {t_an:.1f} s"
    )
    print(f"total {total:.1f} s = {total / 300:.2f} x the 5-minute budget")
    print(f"one study trial / one exo run-trial (3 cycles, with its start-up) = {t_run / trials / t_one:.2f}")
    doc = json.loads((work / "R" / "report.json").read_text())
    emg = [r for r in doc["outcomes"] if r["outcome"].startswith("emg.") and r["outcome"].endswith(":cycle")]
    for r in emg:
        m = {s["condition"]: s["mean"] for s in r["summary"]}
        grows = m["off"] > m["half"] > m["full"]
        print(
            f"{r['outcome']}: off {m['off']:.2f}, half {m['half']:.2f}, full {m['full']:.2f} "
            f"{'(falls with stiffness)' if grows else '(NOT monotonic)'}"
        )
    print(table)
    if a.keep:
        shutil.copytree(work, a.keep, dirs_exist_ok=True)
    shutil.rmtree(work)


if __name__ == "__main__":
    main()
