"""The study file, schema ``exo-study/1`` (design/study.md), key by key.

Every key is checked like a protocol's: an unknown key, a wrong type, two conditions with one id,
a subject code that is not a code, each refused in one sentence naming the file and the key
(exit status 2). Each condition's protocol (the base protocol with the condition's ``set``) is
resolved and validated here too, before anyone wears the device (:func:`resolve_conditions`).
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from exo_cli.config import from_mapping, param, read_toml
from exo_cli.errors import ConfigError

SCHEMA = "exo-study/1"
Design = Literal["williams", "latin", "random", "fixed"]

#: a subject code: letters and digits only (a BIDS participant label is alphanumeric), with at
#: least one upper-case letter or digit (a code, e.g. P01), never a person's name
CODE = re.compile(r"^[A-Za-z0-9]+$")


@dataclass(frozen=True)
class OrderConfig:
    design: Design = param("williams", "design/study.md: williams, latin, random or fixed")
    seed: int = param(0, "seeds the random design and the simulated subjects", unit="1", ge=0, le=2**31 - 1)
    repeat_blocks: int = param(1, "each condition this many times per session", unit="1", ge=1, le=20)
    rest_s: float = param(120.0, "rest between trials (the runner waits or asks)", unit="s", ge=0, le=3600)


@dataclass(frozen=True)
class MvcConfig:
    protocol: str = param("", "the MVC protocol (relative to the study file), first in each session")
    #: dotted keys of the MVC protocol (``run-trial --set``), e.g. a shorter rehearsal
    set: dict[str, Any] = param({}, "MVC protocol overrides (dotted keys)")


@dataclass(frozen=True)
class Condition:
    id: str = param("", "condition id (letters, digits, - or _; the files' acq- label)")
    label: str = param("", "free text")
    #: dotted protocol keys, as ``run-trial --set`` takes them
    set: dict[str, Any] = param({}, "protocol overrides (dotted keys)")


@dataclass(frozen=True)
class StudyFile:
    schema: str = param("", "exo-study/1")
    name: str = param("", "study name")
    description: str = param("", "free text")
    protocol: str = param("", "the base protocol (relative to the study file)")
    subjects: tuple[str, ...] = param((), "subject codes (P01 ...), never names")
    sessions: int = param(1, "sessions per subject", unit="1", ge=1, le=20)
    outcomes: tuple[str, ...] = param((), "outcomes analysed (design/study.md)")
    order: OrderConfig = field(default_factory=OrderConfig)
    mvc: MvcConfig | None = param(None, "the MVC trial first in each session (optional)")
    conditions: tuple[Condition, ...] = param((), "the conditions")

    @property
    def condition_ids(self) -> list[str]:
        return [c.id for c in self.conditions]

    def condition(self, cid: str) -> Condition:
        for c in self.conditions:
            if c.id == cid:
                return c
        raise KeyError(cid)


@dataclass(frozen=True)
class LoadedStudy:
    """A validated study file: its table, its text and where it came from."""

    path: Path
    text: str
    study: StudyFile
    protocol_path: Path
    mvc_path: Path | None

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


def name_warning(code: str) -> str | None:
    """Why ``code`` looks like a person's name rather than a code, or None."""
    if " " in code.strip() or (code.strip() and code.replace(" ", "").isalpha() and code == code.lower()):
        kind = "contains a space" if " " in code else "is lower-case letters only"
        return (
            f"subject {code!r} looks like a name ({kind}); participants are coded, never named: "
            "use a code such as P01 and keep the key from codes to people outside the study folder"
        )
    return None


def check_code(code: str, where: str) -> None:
    warn = name_warning(code)
    if warn:
        raise ConfigError(f"{where}: {warn}.")
    if not CODE.match(code):
        raise ConfigError(f"{where}: subject code {code!r} must be letters and digits only (e.g. P01).")


def parse_study(data: dict[str, Any], text: str, path: Path, *, base: Path | None = None) -> LoadedStudy:
    """Validate a parsed study table. ``base``: the folder its protocol paths are relative to
    (the study file's own folder unless given)."""
    src = str(path)
    if data.get("schema") != SCHEMA:
        got = data.get("schema")
        raise ConfigError(f"{src}: schema must be {SCHEMA!r}" + (f", not {got!r}." if got else " (it is missing)."))
    study = from_mapping(StudyFile, data, source=src)
    if not study.name:
        raise ConfigError(f"{src}: name is missing.")
    if not study.protocol:
        raise ConfigError(f"{src}: protocol is missing (the base protocol file).")
    if not study.conditions:
        raise ConfigError(f"{src}: conditions is empty: give at least one [[conditions]] table.")
    seen: set[str] = set()
    for i, c in enumerate(study.conditions):
        if not c.id or not re.match(r"^[A-Za-z0-9]+$", c.id):
            raise ConfigError(f"{src}: conditions[{i}].id must be letters and digits (it names the files' acq-).")
        if c.id in seen:
            raise ConfigError(f"{src}: conditions[{i}].id {c.id!r} is used by two conditions; give each its own id.")
        seen.add(c.id)
    codes: set[str] = set()
    for i, s in enumerate(study.subjects):
        check_code(s, f"{src}: subjects[{i}]")
        if s in codes:
            raise ConfigError(f"{src}: subjects[{i}] {s!r} is listed twice.")
        codes.add(s)
    from exo_cli.study.outcomes import check_outcome

    for i, o in enumerate(study.outcomes):
        reason = check_outcome(o)
        if reason:
            raise ConfigError(f"{src}: outcomes[{i}] {o!r}: {reason}.")
    folder = base if base is not None else path.parent
    mvc = folder / study.mvc.protocol if study.mvc is not None and study.mvc.protocol else None
    if study.mvc is not None and not study.mvc.protocol:
        raise ConfigError(f"{src}: mvc.protocol is missing (the MVC protocol file).")
    return LoadedStudy(path=path, text=text, study=study, protocol_path=folder / study.protocol, mvc_path=mvc)


def load_study(path: str | Path, *, base: Path | None = None) -> LoadedStudy:
    path = Path(path)
    data, text = read_toml(path, "study")
    return parse_study(data, text, path, base=base)


def with_subjects(loaded: LoadedStudy, codes: list[str]) -> LoadedStudy:
    """The study with ``codes`` as its subjects (``--simulate-subjects N`` when the file lists none)."""
    from dataclasses import replace

    return replace(loaded, study=replace(loaded.study, subjects=tuple(codes)))
