"""``bicrl plot``: the figures of a POSTERIOR.nc, as PNG files in one folder.

Files written into ``--out DIR`` (:data:`OUTPUT_FILES`, made by
:data:`bicrl.analysis.figures.FIGURES`), all-or-nothing (:func:`bicrl.io.atomic_write_all`)
and only once every figure is drawn, so a failed or interrupted run leaves the folder's
earlier figures as they were, never a mix of two runs' figures:

``constraint_map.png``
    The posterior mean of every constraint bit, the truth, goals, starts, the
    demonstrations and the states they never approach.
``penalty.png``
    The penalty's trace, rank plot and per-chain distributions (ArviZ).
``ppc.png``
    Observed against posterior predictive visit counts.

Each figure's title gives the convergence verdict stored in the file. Only the posterior
file is read: what the figures need beside the draws is stored in it
(:mod:`bicrl.analysis.model_groups`).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from bicrl.cli.options import HelpFormatter, UsageError, integer_at_least
from bicrl.cli.report import refuse_non_state_posterior
from bicrl.samplers.source_signatures import module_constant

__all__ = ["OUTPUT_FILES", "add_parser", "default_out", "files", "run"]

OUTPUT_FILES = ("constraint_map.png", "penalty.png", "ppc.png")
"""What ``bicrl plot`` writes into ``--out DIR``, all-or-nothing (the keys of ``bicrl.analysis.figures.FIGURES``)."""

DEFAULT_DPI = 150


def add_parser(commands) -> None:
    """Add ``plot`` to the sub-parsers ``commands``."""
    plot = commands.add_parser(
        "plot",
        help="figures of a posterior: constraint map, penalty chains, posterior predictive check",
        description=(
            "Write constraint_map.png, penalty.png and ppc.png into one folder, all three or none (an "
            "earlier set there is replaced only once the new one is complete). Every figure's title "
            "gives the convergence verdict stored in POSTERIOR.nc."
        ),
        formatter_class=HelpFormatter,
    )
    plot.add_argument("posterior", metavar="POSTERIOR.nc", help="written by bicrl infer, demo or active")
    plot.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="folder of the figures, created if missing (its parent must exist); "
        "default: POSTERIOR-figures beside POSTERIOR.nc",
    )
    plot.add_argument(
        "--overlay",
        # Read from the source, so that --help imports no matplotlib.
        choices=module_constant("bicrl.analysis.constraint_map", "OVERLAYS"),
        default="auto",
        help="the demonstrations on the constraint map: one line per trajectory, a circle per visited "
        "state (area ~ visits), or none; auto: trajectories for a point mass, visits otherwise",
    )
    plot.add_argument("--dpi", type=integer_at_least(30, 600), default=DEFAULT_DPI, help="resolution of the PNGs")


def default_out(posterior) -> Path:
    """The default ``--out`` of ``posterior``: ``DIR/run.nc`` -> ``DIR/run-figures``."""
    posterior = Path(posterior)
    return posterior.with_name(f"{posterior.stem}-figures")


def _out(args) -> Path:
    return Path(args.out) if args.out is not None else default_out(args.posterior)


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.io import NamedPath
    from bicrl.io.output_lock import lock_path

    out = _out(args)
    outputs = [NamedPath("--out", out / name) for name in OUTPUT_FILES]
    outputs.append(NamedPath("--out", lock_path(out / OUTPUT_FILES[0]), f"the lock file of the figures in {out}"))
    return outputs, [NamedPath("POSTERIOR.nc", Path(args.posterior))]


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    if not out.exists() and not out.parent.is_dir():
        raise UsageError(f"--out: folder {out.parent} does not exist")


def run(args) -> int:
    """Run ``bicrl plot``; return the exit status.

    Raises
    ------
    UsageError
        ``"<file or option>: <what is wrong>"``: an ``--out`` that is a file or whose parent
        is missing, an unreadable posterior, or groups in it that do not match its states.
    """
    from bicrl.io import read_posterior

    out = _out(args)
    _check_out(out)
    tree = read_posterior(args.posterior)
    refuse_non_state_posterior(tree, args.posterior, "plot")

    import numpyro  # noqa: F401, I001  # before arviz (see the project's API notes)
    from bicrl.analysis.constraint_map import constraint_map_figure
    from bicrl.analysis.figures import FIGURES, verdict_text
    from bicrl.io import atomic_write_all
    from bicrl.io.atomic_writes import remove_stale_temporaries
    from bicrl.io.output_lock import output_lock

    drawers = {**FIGURES, "constraint_map.png": lambda tree: constraint_map_figure(tree, overlay=args.overlay)}
    figures = {}
    for name in OUTPUT_FILES:
        try:
            figures[name] = drawers[name](tree)
        except ValueError as error:  # a stored group that does not match the posterior
            raise UsageError(f"{args.posterior}: {error}") from error
    if "posterior_predictive" not in tree.children:
        print(f"bicrl: note: {args.posterior} has no posterior_predictive group: ppc.png says so", file=sys.stderr)

    # Created only now, so that bad input leaves no empty folder behind.
    out.mkdir(exist_ok=True)
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"--out: folder {out} is not writable")

    def writer(figure):
        return lambda temporary: figure.savefig(temporary, dpi=args.dpi, format="png")

    # One writer per folder: two plots into the same folder at once cannot mix their figures.
    with output_lock(out / OUTPUT_FILES[0]):
        for name in OUTPUT_FILES:  # what a killed run (kill -9) left; none is a live writer's: we hold the lock
            remove_stale_temporaries(out / name)
        atomic_write_all([(out / name, writer(figures[name])) for name in OUTPUT_FILES])
    print(verdict_text(tree))
    print(f"Wrote {', '.join(str(out / name) for name in OUTPUT_FILES)}")
    return 0
