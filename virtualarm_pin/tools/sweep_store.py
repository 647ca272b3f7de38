"""A sweep's folder: its rows (``results.parquet``) and what they were run from (``sweep.json``).

Every row keeps the parameters it ran with (``params``, JSON), and ``sweep.json`` the sweep's
fingerprint (a hash of its base scenario and of what it varies). A resume is refused where the
sweep changed since, naming the first difference; a folder that holds anything is refused without
``--resume`` or ``--overwrite``; a damaged results file is one line.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.io.atomic import replacing, write_text

RESULTS = "results.parquet"
MARKER = "sweep.json"


def fingerprint(description: dict[str, Any]) -> str:
    """A hash of what makes a sweep's runs (its base scenario, grid, random draws, seed)."""
    return hashlib.sha256(json.dumps(description, sort_keys=True, default=str).encode()).hexdigest()


def read_results(out_dir: str | Path) -> list[dict[str, Any]]:
    """Rows already in ``DIR/results.parquet`` (none when absent).

    Raises:
        ParameterError: the file is there but cannot be read (damaged, not a parquet file).

    """
    path = Path(out_dir) / RESULTS
    if not path.is_file():
        return []
    import pandas as pd

    try:
        return pd.read_parquet(path).to_dict("records")
    except Exception as exc:  # pyarrow's errors have no common base worth naming
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError("--out", f"{path} is damaged: {reason}") from None


def write_results(rows: list[dict[str, Any]], path: Path) -> None:
    """The rows, by run, written beside ``path`` and renamed over it."""
    import pandas as pd

    frame = pd.DataFrame(sorted(rows, key=lambda r: r["run"]))
    with replacing(path) as part:
        frame.to_parquet(part, index=False)


def open_folder(
    out: Path, stamp: str, params: dict[int, dict[str, Any]], *, resume: bool, overwrite: bool
) -> list[dict[str, Any]]:
    """Make ``out`` ready for a sweep of fingerprint ``stamp``; the rows already done (on a resume).

    Raises:
        ParameterError: a resume of a sweep that changed, naming the first difference; a folder
            that holds anything without ``resume`` or ``overwrite``; a damaged results file.

    """
    if resume and overwrite:
        raise ParameterError("--resume", "--resume keeps the rows there, --overwrite replaces them: not both")
    rows: list[dict[str, Any]] = []
    if resume:
        rows = read_results(out)
        _check_unchanged(out, stamp, rows, params)
    elif out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ParameterError(
                "--out", f"{out} is not empty: --resume to go on with its runs, --overwrite to replace them"
            )
        for name in (RESULTS, MARKER):
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / MARKER, json.dumps({"fingerprint": stamp, "runs": len(params)}) + "\n")
    return rows


def _check_unchanged(
    out: Path, stamp: str, rows: list[dict[str, Any]], params: dict[int, dict[str, Any]]
) -> None:
    """Refuse to resume rows run from another sweep than the one given now."""
    for row in rows:
        run = int(row["run"])
        stored = row.get("params")
        if not isinstance(stored, str):
            raise ParameterError(
                "--resume", f"run {run} in {out} keeps no parameters (an older sweep): --overwrite"
            )
        before, now = json.loads(stored), json.loads(json.dumps(params.get(run), sort_keys=True))
        if now is None:
            raise ParameterError(
                "--resume", f"the sweep file changed: run {run} of {out} is not in it any more"
            )
        for key in sorted(set(before) | set(now)):
            if before.get(key) != now.get(key):
                raise ParameterError(
                    "--resume",
                    f"the sweep file changed: run {run}'s {key} was {before.get(key)!r}, "
                    f"is now {now.get(key)!r}",
                )
    marker = out / MARKER
    if rows and marker.is_file():
        try:
            recorded = json.loads(marker.read_text()).get("fingerprint")
        except (ValueError, AttributeError):
            recorded = None
        if recorded != stamp:
            raise ParameterError(
                "--resume",
                f"the sweep changed since {out}'s runs (its base scenario or settings): --overwrite",
            )
