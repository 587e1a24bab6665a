"""A tiny study for the tests: the repo's stoop protocol, three conditions, 1 short cycle."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PROTOCOL = REPO / "protocols" / "stoop-8s.toml"
#: one short cycle: the trials take a fraction of a second each
OFF = '"controller.impedance.stiffness_n" = 0.0, "controller.impedance.damping_n_s_per_rad" = 0.0'
HALF = '"controller.impedance.stiffness_n" = 100.0, "controller.impedance.damping_n_s_per_rad" = 10.0'
TINY = (
    '"timing.cycles" = 1, "timing.flexion_s" = 2.0, "timing.extension_s" = 2.0, '
    '"timing.lead_in_s" = 1.0, "timing.ramp_s" = 0.4, "timing.lead_out_s" = 0.2'
)


def study_text(
    *,
    subjects: str | None = None,
    design: str = "williams",
    conditions: str | None = None,
    extra: str = "",
) -> str:
    subj = f"subjects = {subjects}\n" if subjects is not None else ""
    conds = conditions or (
        '[[conditions]]\nid = "off"\nlabel = "transparent"\n'
        f"set = {{ {OFF}, {TINY} }}\n"
        '[[conditions]]\nid = "half"\n'
        f"set = {{ {HALF}, {TINY} }}\n"
        f'[[conditions]]\nid = "full"\nset = {{ {TINY} }}\n'
    )
    return (
        'schema = "exo-study/1"\nname = "tiny"\nprotocol = "stoop-8s.toml"\n'
        f'{subj}outcomes = ["tracking.rmse_n", "model.extensor_force_mean_n"]\n{extra}'
        f'[order]\ndesign = "{design}"\nseed = 3\nrest_s = 30.0\n\n{conds}'
    )


@pytest.fixture
def study_dir(tmp_path: Path) -> Path:
    """A folder with the protocol beside a study file (not yet initialised)."""
    shutil.copy(PROTOCOL, tmp_path / "stoop-8s.toml")
    (tmp_path / "study.toml").write_text(study_text(), encoding="utf-8")
    return tmp_path
