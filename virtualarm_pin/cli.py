"""The ``virtualarm`` command line (interface §3).

Errors in what the user gave end the command with exit status 2 and one line on stderr; a run
that diverges saves what it has and exits with status 1.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from virtualarm_pin.exceptions import SimulationDiverged, VirtualArmError
from virtualarm_pin.scenario import Scenario

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        """One line instead of usage plus message."""
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _progress_printer(label: str):
    """A progress callback that redraws one line on a terminal, or None elsewhere."""
    if not sys.stderr.isatty():
        return None
    start = time.perf_counter()

    def show(t: float, duration: float) -> None:
        elapsed = time.perf_counter() - start
        fraction = t / duration
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else 0.0
        sys.stderr.write(
            f"\r{label}: t = {t:7.3f} / {duration:g} s ({fraction:4.0%}), "
            f"{elapsed:5.1f} s elapsed, ~{eta:4.1f} s left "
        )
        if fraction >= 1:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _simulate(args: argparse.Namespace) -> int:
    scenario = Scenario.load(args.scenario)
    system = scenario.build()
    out = Path(args.out)
    try:
        result = scenario.run(system=system, progress=None if args.quiet else _progress_printer("simulate"))
    except SimulationDiverged as exc:
        exc.result.save(out)  # type: ignore[attr-defined]
        print(f"virtualarm: {exc}; the samples before it are in {out}", file=sys.stderr)
        return 1
    result.save(out)
    summary = result.summary()
    print(
        f"{scenario.source}: {len(result.t)} samples, {system.n_arms} arms, {system.robot.dof} joints "
        f"-> {out}"
    )
    for line in summary.lines():
        print(line)
    return 0


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line each, without the source line."""
    print(f"virtualarm: warning: {message}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``virtualarm``."""
    parser = _Parser(
        prog="virtualarm",
        description="Distributed feedback control of redundant "
        "arms with virtual arms (Tsuji et al.), on Pinocchio.",
    )
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    simulate = commands.add_parser("simulate", help="run a scenario in closed loop")
    simulate.add_argument("scenario", help="scenario file (TOML) or paper:<name>")
    simulate.add_argument("--out", required=True, help="result file to write (.npz)")
    simulate.add_argument("--quiet", action="store_true", help="no progress line")
    simulate.set_defaults(run=_simulate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    args = build_parser().parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        warnings.showwarning = _show_warning
        try:
            return int(args.run(args))
        except VirtualArmError as exc:
            message = str(exc).replace("\n", " ")
            print(f"virtualarm: error: {message}", file=sys.stderr)
            return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
