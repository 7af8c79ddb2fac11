"""The predictor's files: numpy arrays plus a JSON header naming the format and its version.

One `.npz` (no pickles): `header` holds {"format", "version", ...}; every other entry is an
array. Reading checks the format and version, so a file of another kind or an older layout
is a clear error rather than a misread.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def write(path: str | Path, format_name: str, version: int, header: dict, arrays: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    full = {"format": format_name, "version": version, **header}
    with path.open("wb") as out:
        np.savez_compressed(out, header=np.array(json.dumps(full)), **arrays)
    return path


def read(
    path: str | Path, format_name: str, version: int, error: type[ValueError], what: str
) -> tuple[dict, dict[str, np.ndarray]]:
    """The header and the arrays of a file of this format and version, or `error`."""
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            arrays = {k: data[k] for k in data.files if k != "header"}
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise error(f"{path}: cannot read a {what}: {exc}") from exc
    if not isinstance(header, dict):
        raise error(f"{path}: cannot read a {what}: the header is not a mapping")
    if header.get("format") != format_name or header.get("version") != version:
        raise error(
            f"{path}: not a version {version} {what} "
            f"(format {header.get('format')!r}, version {header.get('version')!r})"
        )
    return header, arrays
