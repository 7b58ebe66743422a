"""Command line: ``hydrojax {demo, simulate, verify, sweep, make-log, fit, info, plant}``
(argparse), one module per command, each with ``add_parser``, ``check`` (what argparse cannot
check, before any work) and ``run``. ``--json`` prints exactly one JSON object on stdout;
progress and logs go to stderr."""

import argparse
import gc
import os
import sys
import threading

from hydrojax.cli import checks, demo, fit, info, make_log, output, simulate, sweep, verify
from hydrojax.cli import plant as cli_plant
from hydrojax.numerics.integrate import SAMPLE_DT

COMMANDS = (demo, simulate, verify, sweep, make_log, fit, info)


def build_parser() -> argparse.ArgumentParser:
    """The ``hydrojax`` parser: each command module's ``add_parser``, with the flags every
    command shares (``--json``, ``--quiet``) and those of the machine it runs on
    (``--plant``, ``--reading``)."""
    from hydrojax.plant.params import DEFAULT_READING, FLUIDS, READINGS

    ap = checks.Parser(prog="hydrojax", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    common.add_argument("--quiet", action="store_true", help="no progress on stderr")
    on = argparse.ArgumentParser(add_help=False)  # the machine a command runs on
    on.add_argument("--plant", default=None, type=checks.in_file(".toml"), metavar="FILE",
                    help="a plant file (hydrojax plant init; docs/your-rig.md); default: the "
                         "thesis's backhoe")
    on.add_argument("--reading", default=None, choices=list(READINGS),
                    help=f"without --plant: the reading of Table 3.2 (default: "
                         f"{DEFAULT_READING}; docs/modelling.md)")
    on.add_argument("--fluid", default=None, choices=list(FLUIDS),
                    help="the hydraulic fluid: constant (the thesis's constant bulk "
                         "modulus, 3.18) or air (0.5 %% entrained air: the chambers cannot "
                         "pull a vacuum; docs/modelling.md, 'The fluid'); default: the "
                         "plant file's, else constant")
    for command in COMMANDS:
        command.add_parser(sub, [common, on])
    cli_plant.add_parser(sub, common).set_defaults(func=_plant)
    return ap


def _plant(args):
    return cli_plant.cmd_plant(args, output.emit, output.lines, output.plain)


def _check_arguments(args):
    """What argparse cannot check alone, before any work: a duration too short to mean
    anything (every command), then the command's own ``check``. ``ValueError`` naming the
    flag."""
    duration = getattr(args, "duration", None)
    if duration is not None and args.command != "fit":
        verdict = args.command == "verify"
        least = checks.MIN_SAMPLES["verdict" if verdict else "run"]
        if round(duration / SAMPLE_DT) < least:
            raise ValueError(f"--duration: expected at least {least * SAMPLE_DT:g} s ({least} "
                             f"samples of the 1 kHz law{', for a verdict' if verdict else ''})"
                             f", got {duration:g}")
    check = getattr(args, "check", None)
    if check is not None:
        check(args)


def main(argv: list[str] | None = None) -> int:
    """Run one command on ``argv`` (default: the command line's); returns its exit status:
    0 done, 1 a result that failed (a divergence, a violation), 2 bad input (one line on
    stderr naming the flag), 130 interrupted."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help (0) or a bad argument, reported in one line (2)
        return e.code
    start = getattr(args, "start", None)  # what a command sets before JAX's backend starts
    if start is not None:
        start(args)
    try:
        _check_arguments(args)
    except ValueError as e:
        print(f"hydrojax {args.command}: {e}", file=sys.stderr)
        return 2
    import jax

    import hydrojax

    # float64 before any array is made; programs compiled by an earlier command are loaded
    # from the persistent cache (unless the host program chose a cache of its own)
    cache = None if jax.config.jax_compilation_cache_dir else checks.cache_dir()
    hydrojax.configure(compilation_cache=cache)
    try:
        global _RUNNING
        _RUNNING = args
        return args.func(args)
    except ValueError as e:  # bad input: our messages name the field; no traceback
        print(f"hydrojax {args.command}: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a file that could not be written or read
        print(f"hydrojax {args.command}: {e.filename or ''}: {e.strerror or e}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(_stopped(args), file=sys.stderr)
        return 130


def _stopped(args):
    """The one line of an interrupted command: how far it got and how to resume."""
    resumable = {"sweep": getattr(args, "out", None), "fit": getattr(args, "resume",
                                                                      None)}.get(args.command)
    done = getattr(args, "points_done", None)
    return (f"hydrojax {args.command}: stopped"
            + (f" after {done[0]} of {done[1]} points" if done else "")
            + (f"; the work so far is in {resumable}: rerun the same command to resume"
               if resumable else ""))


def entry():
    """The ``hydrojax`` console script: ``main`` on the command line's arguments.

    ``gc.freeze()`` before it moves what is imported by then (JAX and hydrojax) out of
    every later collection's way, and after it moves what the command made, so that the
    interpreter's exit does not traverse it all once more (docs/performance.md, "The
    command line's runs"). Only the console script does this: ``main`` called from Python
    leaves the host program's collector alone."""
    gc.freeze()
    _answer_ctrl_c()
    code = main()
    gc.freeze()
    return code


_WAKEUP = None


_RUNNING = None  # the command ``main`` runs: what an interrupt reports


_STOPPING = threading.Lock()


def _stop_now(code=130):
    """Print the interrupted command's line and end the process at once. Unwinding a
    KeyboardInterrupt through XLA's threads can abort the process (SIGABRT); files are
    written whole or not at all (``hydrojax.io.atomic``), so ending it loses nothing half-done."""
    if not _STOPPING.acquire(blocking=False):
        return
    if _RUNNING is not None:
        line = _stopped(_RUNNING)
    else:
        line = f"hydrojax {sys.argv[1] if len(sys.argv) > 1 else ''}: stopped".replace("  ", " ")
    print(line, file=sys.stderr, flush=True)
    os._exit(code)


def _answer_ctrl_c():
    """Ctrl-C ends the console script within a moment, even inside a compiled computation.

    Python runs its SIGINT handler only between bytecodes, so not while XLA runs a long
    simulation; the C-level handler also writes to a wakeup socket, and a watcher thread
    (XLA releases the GIL) reads it. Whichever runs first prints the one-line message and
    exits with 130 (``_stop_now``)."""
    import signal
    import socket

    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        return  # not the main thread, or the caller ignores or handles SIGINT itself
    global _WAKEUP
    r, w = _WAKEUP = socket.socketpair()  # kept: a collected socket would close the fd
    w.setblocking(False)
    signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
    signal.signal(signal.SIGINT, lambda signum, frame: _stop_now())

    def watch():
        while r.recv(1) != bytes([signal.SIGINT]):
            pass
        _stop_now()

    threading.Thread(target=watch, name="hydrojax-ctrl-c", daemon=True).start()

