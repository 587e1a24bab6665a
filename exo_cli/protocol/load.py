"""A loaded protocol: the file's body (:mod:`exo_cli.protocol.schema`) composed with the
plant's parameters (:mod:`exo_cli.plant_params`, a schema below the protocol: the protocol does
not depend on the simulated plant).

The schema checks every key of a protocol but keeps its plant tables (``[plant]`` and each
subject's ``plant``) as written: what those keys mean is the plant parameters' schema. Loading
composes the two, resolving each subject's plant (the plant's defaults, then the protocol's
``[plant]``, then the subject's table), so a bad plant key is still found when the file is read:
one sentence naming the file and the key path (exit status 2).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from exo_cli.config import read_toml
from exo_cli.errors import ConfigError
from exo_cli.plant_params import SimParams, resolve_sim_params
from exo_cli.protocol.schema import ProtocolBody, Subject, protocol_body


@dataclass(frozen=True)
class Protocol:
    """A loaded protocol: the validated body, its source text and the plant parameters resolved
    per subject (protocol ``[plant]`` over the defaults, then the subject's ``plant`` table)."""

    path: Path
    text: str
    body: ProtocolBody
    sim_params: dict[str, SimParams]
    #: subject id -> the plant file (``--plant-params``) merged over its plant: path and sha256
    plant_files: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.body.name

    @property
    def subjects(self) -> tuple[Subject, ...]:
        return self.body.subjects

    def subject(self, subject_id: str) -> Subject:
        for s in self.body.subjects:
            if s.id == subject_id:
                return s
        known = ", ".join(s.id for s in self.body.subjects)
        raise ConfigError(f"{self.path}: no subject {subject_id!r} (subjects: {known}).")


def load_protocol(path: str | Path, overrides: dict[str, Any] | None = None) -> Protocol:
    """Read and validate a protocol file. ``overrides`` (dotted key paths, see
    :mod:`exo_cli.protocol.overrides`) win over it."""
    path = Path(path)
    data, text = read_toml(path, "protocol")
    return protocol_from_table(data, text, path, overrides)


def protocol_from_table(
    data: dict[str, Any], text: str, path: Path, overrides: dict[str, Any] | None = None
) -> Protocol:
    """Validate an already parsed protocol table (``text`` is what the trial file records)."""
    if overrides:
        from exo_cli.protocol.overrides import apply_overrides

        data = apply_overrides(data, overrides, source=str(path))
    body = protocol_body(data, str(path))
    sim = {
        s.id: resolve_sim_params(body.plant, s.plant, source=str(path), where=f"subjects[{i}]")
        for i, s in enumerate(body.subjects)
    }
    return Protocol(path=path, text=text, body=body, sim_params=sim)
