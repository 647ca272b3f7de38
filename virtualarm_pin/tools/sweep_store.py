"""A sweep's folder: its rows (``results.parquet``) and what they were run from (``sweep.json``).

Every row keeps the parameters it ran with (``params``, JSON), and ``sweep.json`` the sweep's
fingerprint (a hash of its base scenario, of what it varies, and of the files its robot is read
from: the URDF or MJCF and its includes, the SRDF, every mesh; :func:`robot_files`). A resume is
refused where the sweep changed since, naming the first difference (before, a URDF edited from
0.5 to 0.9 m resumed and mixed rows of two robots), where rows are there without ``sweep.json``,
and where the results file is not the one a sweep writes (columns ``run``, ``status`` and
``params`` of their types, each run once); a folder that holds anything is refused without
``--resume`` or ``--overwrite``; a damaged results file is one line.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.io.atomic import replacing, write_text

RESULTS = "results.parquet"
MARKER = "sweep.json"


def fingerprint(description: dict[str, Any]) -> str:
    """A hash of what makes a sweep's runs (its base scenario, grid, random draws, seed)."""
    return hashlib.sha256(json.dumps(description, sort_keys=True, default=str).encode()).hexdigest()


def robot_files(robot: Any) -> dict[str, str]:
    """What a robot was read from, each file by its path and content hash (SHA-256).

    The URDF (by its text, which a robot keeps) or the MJCF file and the files it includes, the
    SRDF, and every mesh of its visual and collision geometry that is a file.
    """
    from virtualarm_pin.model.mjcf_include import included_files

    files: dict[str, str] = {"urdf_text": hashlib.sha256(robot.urdf_text.encode()).hexdigest()}
    paths = [*included_files(Path(robot.mjcf_path))] if robot.mjcf_path else []
    paths += [Path(robot.srdf)] if robot.srdf else []
    for model in (robot.visual_model, robot.collision_model):
        paths += [
            Path(g.meshPath) for g in model.geometryObjects if g.meshPath and Path(g.meshPath).is_file()
        ]
    for path in sorted(set(paths)):
        files[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return files


def read_results(out_dir: str | Path) -> list[dict[str, Any]]:
    """Rows already in ``DIR/results.parquet`` (none when absent), checked against what a sweep writes.

    Raises:
        ParameterError: the file is there but cannot be read (damaged, not a parquet file), or is
            not a sweep's (a column missing or of another type, a run twice).

    """
    path = Path(out_dir) / RESULTS
    if not path.is_file():
        return []
    import pandas as pd

    try:
        rows = pd.read_parquet(path).to_dict("records")
    except Exception as exc:  # pyarrow's errors have no common base worth naming
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError("--out", f"{path} is damaged: {reason}") from None
    seen: set[int] = set()
    for k, row in enumerate(rows):
        why = _not_a_row(row, seen)
        if why is not None:
            raise ParameterError("--resume", f"{path} is no sweep's results: row {k} {why}: --overwrite")
    return rows


def _not_a_row(row: dict[str, Any], seen: set[int]) -> str | None:
    """Why a row is not one a sweep writes (``seen``: the runs before it, this one added); None if it is."""
    run, status, params = row.get("run"), row.get("status"), row.get("params")
    if isinstance(run, bool) or not isinstance(run, (int, np.integer)) or run < 0:
        return f"has no run number (run = {run!r})"
    if int(run) in seen:
        return f"repeats run {run}"
    seen.add(int(run))
    if not isinstance(status, str):
        return f"has no status (status = {status!r})"
    try:
        if not isinstance(params, str) or not isinstance(json.loads(params), dict):
            raise ValueError
    except ValueError:
        return f"keeps no parameters as JSON (params = {params!r})"
    return None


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
    if rows and not marker.is_file():
        raise ParameterError(
            "--resume", f"{out} has runs but no {MARKER}: what they were run from is unknown: --overwrite"
        )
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
