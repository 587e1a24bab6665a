"""The simulated subject's EMG into a trial file: ``/streams/emg`` (design/emg.md's layout,
through :mod:`exo_cli.trial.streams`) and ``/truth/emg_activation``.

:class:`SimEmgHook` is what the session hands a simulated trial's writer
(``TrialWriter.before_close``): when the trial's last rows are in the file, it reads ``/truth``
and ``/signals`` back, computes the EMG of the whole trial at once (:mod:`exo_cli.emg.simulate`)
and writes it before the file's status is set and the file compressed (or, in a file whose
samples are compressed as written, compressed as it writes: every block it appends is whole
chunks but the last). The control loop never pays for it. With the separate writer process,
which cannot take the hook, :func:`exo_cli.run.file_hooks.run_pending` runs it on the closed file.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass, field

import h5py
import numpy as np

from exo_cli.emg.simulate import FS_HZ, SimEmgOptions
from exo_cli.models.params import BodyParams
from exo_cli.protocol.schema import ProtocolBody, Subject
from exo_cli.trial.chunks import ChunkAppender
from exo_cli.trial.layout import index_now
from exo_cli.trial.streams import StreamAppender, StreamMeta
from exo_cli.trial.writer import RUNNING_FILTERS, STORAGE

STREAM_NAME = "emg"
ACTIVATION = "truth/emg_activation"


def stream_meta(body: ProtocolBody, subject: Subject, seed: int) -> StreamMeta:
    ch = body.emg.channels
    return StreamMeta(
        name=STREAM_NAME,
        type="EMG",
        source_id=f"exo-sim-emg-{subject.id}-seed{seed}",
        nominal_rate_hz=FS_HZ,
        channel_labels=tuple(c.label for c in ch),
        channel_units=("V",) * len(ch),
        muscles=tuple(c.muscle for c in ch),
        sides=tuple(c.side for c in ch),
        levels=tuple(c.level for c in ch),
    )


@dataclass(frozen=True)
class SimEmgHook:
    """Writes the simulated EMG of ``subject`` into an open trial file (see module docstring)."""

    body: ProtocolBody
    subject: Subject
    seed: int
    options: SimEmgOptions = field(default_factory=SimEmgOptions)

    def __call__(self, f: h5py.File) -> None:
        from exo_cli.emg.simulate import BLOCK_ROWS, constants_json, plan, raw_blocks

        sig, truth = f["signals"], f["truth"]
        motion = self.subject.motion
        p = plan(
            time_s=sig["time"][()],
            true_angle_rad=truth["trunk_angle"][()],
            true_tension_n=truth["tension_exo"][()],
            cycle=sig["cycle"][()],
            phase=sig["phase"][()],
            kind=self.body.kind,
            body=BodyParams.for_subject(
                self.subject.body_mass_kg, self.subject.height_m, load_mass_kg=float(self.body.load_kg)
            ),
            subject=self.subject.id,
            seed=self.seed,
            labels=self.body.emg.labels,
            peak_flexion_rad=motion.peak_angle_rad if motion.kind == "stoop" else 0.0,
            protocol_name=self.body.name,
            trial_key=zlib.crc32(str(f.attrs.get("config_json", "")).encode()),
        )
        c = len(self.body.emg.channels)
        # the simulated stream has no LSL clock of its own: its "LSL" stamps are trial time
        # a file compressed as written (exo_cli.trial.chunks) has no copy at close to compress these
        packed = f["signals/force"].compression is not None
        app = StreamAppender.create(f, stream_meta(self.body, self.subject, self.seed), compressed=packed)
        app.set_attrs(
            {
                "simulated": "the simulated subject's EMG (exo_cli.emg.simulate); time_lsl is trial time",
                "description": "raw surface EMG, volts, one column per montage channel",
            }
        )
        ds = f.create_dataset(
            ACTIVATION,
            shape=(0, c),
            maxshape=(None, c),
            dtype=np.float32,
            chunks=(4096, c),
            **(STORAGE.filters() if packed else {}),
        )
        index_now(ds)
        ds.attrs["unit"] = "1"
        ds.attrs["description"] = (
            "activation the simulated EMG was drawn from, at /streams/emg/time "
            "(N_emg x C, columns as its channel_labels)"
        )
        ds.attrs["filters"] = f"{STORAGE.closed_filters if packed else RUNNING_FILTERS}; exact"
        act = ChunkAppender(ds, STORAGE.deflate_level) if packed else None
        i0 = 0
        for block in raw_blocks(p.activation, p.constants, p.noise_seed, self.options, BLOCK_ROWS):
            i1 = i0 + block.shape[0]
            app.append(block, p.time_s[i0:i1], p.time_s[i0:i1])
            rows = np.repeat(p.activation[i0:i1, None], c, axis=1).astype(np.float32)
            if act is not None:
                act.append(rows)
            else:
                ds.resize(i1, axis=0)
                ds[i0:i1] = rows
            i0 = i1
        app.finish()
        if act is not None:
            act.finish()
        app.set_expected(int(p.time_s.size))
        cfg = json.loads(f.attrs["config_json"]) if "config_json" in f.attrs else {}
        cfg["emg_simulated"] = json.loads(constants_json(p.constants, self.options))
        f.attrs["config_json"] = json.dumps(cfg, sort_keys=True, default=str)
