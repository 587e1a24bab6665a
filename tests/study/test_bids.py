"""exo study export --format bids: EMG through mne-bids as BDF (read back by mne-bids), the EMG
extension's channels.tsv columns, Motion-BIDS files, codes only."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
from study_fixtures import PROTOCOL, study_text
from typer.testing import CliRunner

from exo_cli.cli.main import app

pytest.importorskip("mne_bids")
pytest.importorskip("edfio")
runner = CliRunner()


def test_export_bids(tmp_path: Path) -> None:
    import warnings

    from mne_bids import BIDSPath, read_raw_bids

    from exo_cli.trial.streams import read_stream, stream_names

    shutil.copy(PROTOCOL, tmp_path / "stoop-8s.toml")
    (tmp_path / "study.toml").write_text(study_text(subjects='["P01"]'))
    S, B = tmp_path / "S", tmp_path / "B"
    assert runner.invoke(app, ["study", "init", str(tmp_path / "study.toml"), "--out", str(S)]).exit_code == 0
    assert runner.invoke(app, ["study", "run", str(S), "--limit", "1"]).exit_code == 0
    src = next((S / "sub-P01" / "ses-1").glob("*_exo.h5"))
    r = runner.invoke(app, ["study", "export", str(S), "--format", "bids", "--out", str(B)])
    assert r.exit_code == 0, r.output
    motion = list(B.glob("sub-P01/ses-1/motion/*_tracksys-imu_*_motion.tsv"))
    assert len(motion) == 1 and np.loadtxt(motion[0]).shape[1] == 2
    assert (B / "participants.tsv").read_text() == "participant_id\nsub-P01\n"
    if not stream_names(src):
        pytest.skip("the simulated plant wrote no EMG stream (exo_cli.emg's simulated subject not present)")
    bp = BIDSPath(subject="P01", session="1", task="stoop", acquisition="off", run=1, datatype="emg", root=B)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = read_raw_bids(bp, verbose=False)
    s = read_stream(src, "emg")
    assert raw.ch_names == list(s.meta.channel_labels)
    got = raw.get_data()
    n = s.data.shape[0]
    # BDF writes whole data records: mne pads the last one with edge values (under 1 s)
    assert n <= got.shape[1] < n + raw.info["sfreq"] and got.shape[0] == s.data.shape[1]
    got = got[:, :n]
    scale = np.abs(s.data).max()
    assert np.max(np.abs(got - s.data.T)) < 1e-4 * scale  # BDF: 24 bits over the recorded range
    rows = list(csv.DictReader((bp.copy().update(suffix="channels", extension=".tsv").fpath).open(), delimiter="\t"))
    assert all(r["target_muscle"] not in ("", "n/a") and r["placement_scheme"] == "ChannelSpecific" for r in rows)
    again = runner.invoke(app, ["study", "export", str(S), "--format", "bids", "--out", str(B)])
    assert again.exit_code == 1 and "not empty" in again.output
