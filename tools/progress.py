"""A one-line text progress bar on stderr, for the offline commands' long loops."""

from __future__ import annotations

import sys


def print_progress(done: int, total: int, label: str = "items") -> None:
    """Redraw `label [####....] done/total`; every 2 % of the way and at the end."""
    if done % max(total // 50, 1) and done != total:
        return
    filled = int(30 * done / max(total, 1))
    sys.stderr.write(f"\r{label} [{'#' * filled}{'.' * (30 - filled)}] {done}/{total}")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()
