"""The ``bicrl`` command line: demo, simulate, infer, summarize, predict, plot, plan, active and compare.

One module per command (:data:`COMMANDS`), each with ``add_parser(commands)``,
``files(args)`` (what it reads and writes) and ``run(args)``; :mod:`~bicrl.cli.options`
holds the shared option types and defaults, :mod:`~bicrl.cli.report` the printed report,
:mod:`~bicrl.cli.files` the checks before any work, :mod:`~bicrl.cli.termination` SIGTERM
handled as Ctrl-C and :mod:`~bicrl.cli.compile_notice` the notice while JAX compiles.

Every command validates all of its input (options, ENV.json, DEMOS.csv, output paths)
before JAX compiles anything; bad input exits with status 2 and one line on stderr,
``bicrl: error: <file or option>: <what is wrong>``. An output that is an input (through
symlinks and hard links too), a directory or a special file is refused first (each
command's ``files``). Outputs are written atomically, and a command's several outputs
all-or-nothing (:mod:`bicrl.io.atomic_writes`), so a failed run never replaces an existing
file. JAX, NumPyro and ArviZ are imported only once a command runs, so that ``--help`` and
usage errors are instant.
"""

from __future__ import annotations

import argparse
import os
import sys

from bicrl import __version__
from bicrl.cli import active, compare, demo, infer, plan, plot, predict, simulate, summarize
from bicrl.cli.options import DEFAULT_CHAINS, Parser, UsageError
from bicrl.cli.termination import EXIT_INTERRUPTED, exit_status_of, sigterm_as_interrupt
from bicrl.compilation_cache import enable_compilation_cache

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]

EXIT_USAGE = 2
EXIT_FAILURE = 1
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports a writer whose reader went away

COMMANDS = {
    "demo": demo,
    "simulate": simulate,
    "infer": infer,
    "compare": compare,
    "summarize": summarize,
    "predict": predict,
    "plot": plot,
    "plan": plan,
    "active": active,
}
"""The command modules by name, in the order ``--help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``bicrl`` (errors raise :class:`UsageError`)."""
    parser = Parser(prog="bicrl", description="Bayesian inverse constrained reinforcement learning (BICRL).")
    parser.add_argument("--version", action="version", version=f"bicrl {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS.values():
        command.add_parser(commands)
    return parser


def _one_line(message: str) -> str:
    return " ".join(str(message).split())


def _spread_chains_over_cores(args) -> None:
    """Let JAX see one CPU device per core (up to the chains a command runs), so that chains run side by side.

    It must run before anything starts JAX's backend (reading an environment makes arrays):
    XLA reads the device count once. Called again in a process where JAX runs already (the
    tests call :func:`main` in-process), it changes nothing there. No-op on accelerators.
    """
    chains = DEFAULT_CHAINS if args.command == "demo" else getattr(args, "chains", 1)
    flags = os.environ.get("XLA_FLAGS", "")
    if chains > 1 and "xla_force_host_platform_device_count" not in flags:
        # What numpyro.set_host_device_count does, without importing numpyro (and so JAX, about a
        # second) before the inputs are validated: a bad file must fail at once.
        devices = min(chains, os.cpu_count() or 1)
        os.environ["XLA_FLAGS"] = " ".join([f"--xla_force_host_platform_device_count={devices}", *flags.split()])


def _check_files(args) -> None:
    """Refuse, before the command runs, an output that is an input, a directory or a special file."""
    from bicrl.io import check_outputs

    check_outputs(*COMMANDS[args.command].files(args))


def main(argv=None) -> int:
    """Run ``bicrl`` with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    SIGTERM is handled as Ctrl-C (:mod:`bicrl.cli.termination`): ``infer`` writes what it has
    and a checkpoint, and the exit status is 143. A reader that goes away
    (``bicrl summarize ... | head``) ends the command quietly with status 141.

    Returns
    -------
    int
        0 on success, 2 on bad input (after one line on stderr), 1 on a library's
        runtime error (one line), 130 on Ctrl-C, 143 on SIGTERM, 141 on a broken pipe.
    """
    parser = build_parser()
    status = EXIT_USAGE
    try:
        with sigterm_as_interrupt():
            args = parser.parse_args(argv)
            _spread_chains_over_cores(args)
            enable_compilation_cache()
            if args.command is None:
                commands = ("demo", "simulate", "infer", "summarize", "plot", "plan", "active", "compare")
                raise UsageError(f"a command is required: {', '.join(commands)}")
            _check_files(args)
            status = COMMANDS[args.command].run(args)
            sys.stdout.flush()  # here, where a reader gone away is a BrokenPipeError handled below, not at exit
            return status
    except SystemExit as exit_request:  # --help and --version
        return exit_request.code if isinstance(exit_request.code, int) else 0
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except (UsageError, ValueError) as error:
        message = str(error)
    except OSError as error:
        message = f"{error.filename}: {error.strerror}" if error.filename and error.strerror else str(error)
    except (RuntimeError, MemoryError) as error:
        # A library's error that no check caught (netCDF's "HDF error", XLA's RESOURCE_EXHAUSTED): one line.
        message, status = f"{type(error).__name__}: {error}", EXIT_FAILURE
    except KeyboardInterrupt as interrupt:
        status = exit_status_of(interrupt)
        print("bicrl: interrupted" if status == EXIT_INTERRUPTED else "bicrl: terminated", file=sys.stderr)
        return status
    print(f"bicrl: error: {_one_line(message)}", file=sys.stderr)
    return status


def _quiet_broken_pipe() -> int:
    """After stdout's reader went away: point stdout at /dev/null, so that the exit's flush cannot fail again.

    As the Python documentation recommends (signal module, "Note on SIGPIPE").
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # stdout replaced by something without a descriptor
        pass
    return EXIT_BROKEN_PIPE
