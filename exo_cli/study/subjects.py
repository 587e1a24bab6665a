"""Subjects of a study: simulated subjects drawn from design/plant.md's ranges, and each
condition's protocol resolved for a subject.

A listed subject the protocol does not describe is, on the simulated plant, a simulated subject
(design/study.md): its body, motion and plant are drawn from the ranges by the study's seed and
its code only (:func:`exo_cli.study.designs.subject_rng`), so the same subject is the same
person in every condition, and adding a subject changes nobody else.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_cli.errors import ConfigError
from exo_cli.protocol.load import Protocol, protocol_from_table
from exo_cli.study.designs import subject_rng
from exo_cli.study.studyfile import LoadedStudy

DEG = math.pi / 180.0
#: design/plant.md "Human and interface": subject means 90-110 deg, cycle-to-cycle SD 3-5 deg,
#: cycle duration SD 0.1-0.3 s
PEAK_ANGLE_RAD = (90 * DEG, 110 * DEG)
PEAK_ANGLE_SD_RAD = (3 * DEG, 5 * DEG)
CYCLE_TIME_SD_S = (0.1, 0.3)
#: [P] Fig. 13: the peak at about 43 % of the cycle; [E] +-3 points between subjects
BOTTOM_FRACTION = (0.40, 0.46)
#: [E] adult body mass and height, roughly the 5th-95th percentiles of adults (design/models.md
#: scales the segments by them)
BODY_MASS_KG = (55.0, 95.0)
HEIGHT_M = (1.60, 1.90)


def _nest(flat: dict[str, float]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        section, _, name = key.partition(".")
        out.setdefault(section, {})[name] = value
    return out


def simulated_subject(seed: int, code: str) -> dict[str, Any]:
    """The ``[[subjects]]`` table of simulated subject ``code``: body, motion and plant drawn
    from plant.md's ranges (the plant through :func:`exo_cli.twin.recovery.draw_plant`, which
    takes every range from ``plant.sim.params``' ``spread``)."""
    from exo_cli.twin.recovery import draw_plant

    rng = subject_rng(seed, code, "subject")
    body = {"body_mass_kg": float(rng.uniform(*BODY_MASS_KG)), "height_m": float(rng.uniform(*HEIGHT_M))}
    motion = {
        "peak_angle_rad": float(rng.uniform(*PEAK_ANGLE_RAD)),
        "peak_angle_sd_rad": float(rng.uniform(*PEAK_ANGLE_SD_RAD)),
        "cycle_time_sd_s": float(rng.uniform(*CYCLE_TIME_SD_S)),
        "bottom_fraction": float(rng.uniform(*BOTTOM_FRACTION)),
    }
    plant = _nest(draw_plant(subject_rng(seed, code, "plant")))
    return {"id": code, **body, "motion": motion, "plant": plant}


def trial_seed(seed: int, code: str) -> int:
    """The simulated plant's seed of a subject's trials: the study's seed and the subject's code.
    One seed per subject, not per trial: design/emg.md draws the simulated EMG constants (the
    electrode gains) from the subject and the seed, so the subject's MVC trial and lifting
    trials must share it for the %MVC to mean anything; the conditions then differ only by
    what the condition sets."""
    return int(subject_rng(seed, code, "trial").integers(0, 2**31 - 1))


@dataclass
class Resolver:
    """Each condition's protocol, resolved for a subject, cached (the text is parsed once)."""

    loaded: LoadedStudy
    plant: str = "sim"

    def __post_init__(self) -> None:
        self._tables: dict[Path, tuple[dict[str, Any], str]] = {}
        self._cache: dict[tuple[str, str], Protocol] = {}

    def _table(self, path: Path) -> tuple[dict[str, Any], str]:
        if path not in self._tables:
            from exo_cli.config import read_toml

            data, text = read_toml(path, "protocol")
            self._tables[path] = (data, text)
        data, text = self._tables[path]
        return tomllib.loads(text), text

    def protocol(self, condition: str, code: str) -> Protocol:
        """The protocol of ``condition`` (a condition id, or ``"mvc"``) for subject ``code``; the
        subject alone, described by the protocol or simulated."""
        key = (condition, code)
        if key in self._cache:
            return self._cache[key]
        st = self.loaded.study
        src = self.loaded.path
        if condition == "mvc":
            if self.loaded.mvc_path is None:
                raise ConfigError(f"{src}: the study has no [mvc] protocol.")
            path, sets, where = self.loaded.mvc_path, dict(st.mvc.set if st.mvc else {}), "mvc"
        else:
            i = st.condition_ids.index(condition)
            path, sets, where = self.loaded.protocol_path, dict(st.conditions[i].set), f"conditions[{i}] ({condition})"
        data, text = self._table(path)
        subjects = [s for s in data.get("subjects", []) if isinstance(s, dict) and s.get("id") == code]
        if not subjects:
            # the rig: the protocol's default body (participants.tsv)
            subjects = [simulated_subject(st.order.seed, code)] if self.plant == "sim" else [{"id": code}]
        data["subjects"] = subjects
        try:
            if not isinstance(sets, dict):
                raise ConfigError("set must be a table of dotted keys")
            protocol = protocol_from_table(data, text, path, sets)
        except ConfigError as err:
            raise ConfigError(f"{src}: {where}: {err}".rstrip(".") + ".") from None
        self._cache[key] = protocol
        return protocol
