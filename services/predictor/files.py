"""The predictor's files: numpy arrays plus a JSON header naming the format and its version.

One `.npz` (no pickles): `header` holds {"format", "version", ...}; every other entry is an
array. Reading checks the format and version, so a file of another kind or an older layout
is a clear error rather than a misread.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np


def write(path: str | Path, format_name: str, version: int, header: dict, arrays: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    full = {"format": format_name, "version": version, **header}
    # Written aside and renamed: an interrupted write never leaves half a file in its place.
    partial = path.with_name(path.name + ".partial")
    with partial.open("wb") as out:
        np.savez_compressed(out, header=np.array(json.dumps(full)), **arrays)
    os.replace(partial, path)
    return path


def read(
    path: str | Path, format_name: str, version: int, error: type[ValueError], what: str
) -> tuple[dict, dict[str, np.ndarray]]:
    """The header and the arrays of a file of this format and version, or `error`."""
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            arrays = {k: data[k] for k in data.files if k != "header"}
    except (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile,
            zlib.error) as exc:  # fmt: skip
        raise error(f"{path}: cannot read a {what}: {exc}") from exc
    if not isinstance(header, dict):
        raise error(f"{path}: cannot read a {what}: the header is not a mapping")
    if header.get("format") != format_name or header.get("version") != version:
        raise error(
            f"{path}: not a version {version} {what} "
            f"(format {header.get('format')!r}, version {header.get('version')!r})"
        )
    return header, arrays
