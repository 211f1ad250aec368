"""``trace.npz``, the source of truth of a run: written as numpy's ``savez_compressed`` does,
but deflated at level 1 — float64 traces compress as well at level 1 as at the default, in
less than half the time, and a long run spends seconds there."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

#: zlib level of the members (1: fastest; higher levels barely shrink float64 data).
LEVEL = 1


def write_trace(path: Path, trace: dict[str, np.ndarray]) -> None:
    """Write ``trace`` (name → array) to ``path`` as an ``.npz`` that ``np.load`` reads."""
    partial = path.with_name(path.name + ".partial")
    with zipfile.ZipFile(partial, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=LEVEL,
                         allowZip64=True) as archive:
        for name, value in trace.items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
    partial.replace(path)
