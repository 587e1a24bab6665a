"""exo attach's digest (the comparison of a trial file with its copy before the swap) is bounded
like every reader (issue #26): a dataset the file cannot hold is refused in one sentence, and a
large one is hashed in blocks, never read whole."""

from __future__ import annotations

import shutil
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest

from exo_cli.errors import TrialFileError
from exo_cli.io.attach import changed_objects, digest


def _file(path: Path, n: int) -> Path:
    with h5py.File(path, "w") as f:
        f.attrs["schema"] = "exo-trial/1"
        g = f.create_group("signals")
        g.create_dataset("force", data=np.arange(n, dtype=np.float64), chunks=(min(n, 1 << 16),))
        g["force"].attrs["unit"] = "N"
        f.create_dataset("labels", data=np.array(["a", "bc"], dtype=h5py.string_dtype()))
    return path


def test_digest_sees_one_changed_value_in_the_last_block(tmp_path: Path) -> None:
    a = _file(tmp_path / "a.h5", 3_000_000)  # 24 MB: three blocks
    b = tmp_path / "b.h5"
    shutil.copy(a, b)
    assert digest(a) == digest(b)
    assert changed_objects(a, b, []) == []
    with h5py.File(b, "r+") as f:
        f["signals/force"][-1] = -1.0
    assert changed_objects(a, b, []) == ["signals/force"]
    with h5py.File(b, "r+") as f:
        f["signals/force"].attrs["unit"] = "kN"
    assert "signals/force@unit" in changed_objects(a, b, [])


def test_digest_holds_a_block_not_the_dataset(tmp_path: Path) -> None:
    a = _file(tmp_path / "a.h5", 6_000_000)  # 48 MB
    tracemalloc.start()
    try:
        digest(a)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 48e6 / 2, peak


def test_digest_refuses_a_declared_size_the_file_cannot_hold(tmp_path: Path) -> None:
    a = _file(tmp_path / "a.h5", 1000)
    with h5py.File(a, "r+") as f:
        f.create_dataset("signals/huge", shape=(10**10,), maxshape=(None,), chunks=(4096,), dtype="f8")
    with pytest.raises(TrialFileError) as err:
        digest(a)
    text = str(err.value)
    assert text.startswith(f"{a}: dataset 'signals/huge' declares 10000000000 values") and "\n" not in text
