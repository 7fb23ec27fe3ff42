"""``agf-net`` command line: the only module that knows argv and exit codes.

Exit codes: 0 success; 2 bad input or usage (one line on stderr, nothing
written); 3 a solver did not converge (nothing written).  Every command that
prints a result ends stdout with one JSON line of its headline figures.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import sys
import time
import warnings

from .errors import ConvergenceError, InputError

EXIT_OK, EXIT_INPUT, EXIT_CONVERGENCE = 0, 2, 3


# what argparse takes for a negative number, not an option: also exponents ("--beta -1e4";
# argparse's own pattern knows only -10 and -1.5, and read "-1e4" as an unknown option)
_NEGATIVE_NUMBER = re.compile(r"^-((\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|inf|infinity|nan)\Z", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message):  # one line, exit 2
        raise InputError(message)


def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    return str(o)


def print_json(obj) -> None:
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    print(json.dumps(clean(obj), default=_json_default))


def positive_float(text: str) -> float:
    """argparse type: a positive finite number (argparse names the flag in its message)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


# ----------------------------------------------------------------------------
def cmd_relax(args) -> int:
    from .io import check_out_file, load_network, save_network
    from .solvers import METHODS, relax

    check_out_file(args.out)
    net = load_network(args.input)
    approximate = bool(getattr(METHODS.get(args.method), "approximate", False))
    t0 = time.perf_counter()
    with _step_progress(args.method) as progress:
        options = {"progress": progress} if progress is not None else {}
        res = relax(net, method=args.method, ftol=args.ftol, **options)
    fallbacks = []
    if approximate and not res.converged:
        # an approximation is not an equilibrium: exit 3 (INTERFACES.md), unless it was asked for as
        # such; a fallback would replace it by the exact answer, which is another method
        if not (args.accept_approximate and res.stats.get("step_taken", True)):
            hint = "" if args.accept_approximate else "; --accept-approximate writes it anyway"
            why = ("" if res.at_saddle else  # the message says why (a saddle, at any max|F|)
                   f", max|F| = {res.max_force:.3e} > ftol {args.ftol:g}")
            raise ConvergenceError(f"{res.method} is approximate: {res.message}{why}{hint}", res)
        warnings.warn(f"{res.method} is approximate ({res.message}): the result is not an equilibrium "
                      f"(max|F| = {res.max_force:.3e} > ftol {args.ftol:g})", RuntimeWarning, stacklevel=1)
    elif not res.converged and args.fallback and not res.at_saddle:
        # the costlier robust path, and said: a failure of the chosen method is not the last word
        from .solvers import fallback

        with _step_progress("fire") as progress:
            res, record = fallback(net, res, args.ftol, progress=progress)
        fallbacks.append(record)
        warnings.warn(f"{record['method']} did not converge ({record['failure']}); "
                      f"{record['fallback']}: {'converged' if res.converged else 'did not converge'}",
                      RuntimeWarning, stacklevel=1)
    if res.converged and not approximate:
        res = _as_written(res, args)
    seconds = time.perf_counter() - t0
    if not res.converged and not approximate:
        raise ConvergenceError(f"{res.method} did not converge: {res.message}; residual max|F| = "
                               f"{res.max_force:.3e} after {res.iterations} iterations", res)
    save_network(res.network, args.out)
    out = res.summary()
    out["seconds"] = seconds
    out["n"] = net.n
    out["requested_method"] = args.method
    out["approximate"] = approximate  # true: converged says whether the approximation met ftol
    out["fallbacks"] = fallbacks
    print(f"relaxed {net.n} disks, {net.n_bonds} bonds with {res.method}: "
          f"{res.iterations} iterations, max|F| = {res.max_force:.3e}, E = {res.energy:.12g}")
    print_json(out)
    return EXIT_OK


def _as_written(res, args):
    """``res``, or its method's equilibrium from the wrapped positions where the written file
    would not meet ``--ftol`` (:func:`~agf_net.mechanics.wrapped_max_force`)."""
    from . import mechanics as mech
    from .solvers import not_as_written, relax

    fw = mech.wrapped_max_force(res.network, res.max_force, args.ftol)
    if fw is None or fw <= args.ftol:
        return res
    net = res.network
    again = relax(net.with_positions(net.box.wrap(net.pos)), method=res.method, ftol=args.ftol)
    return again if again.converged else not_as_written(res, fw, again)


@contextlib.contextmanager
def _step_progress(method: str):
    """A tqdm bar (on a terminal only) for the step-by-step methods, which can take minutes;
    yields the solvers' ``progress(step, max_force)`` callback, or None for the others."""
    from .solvers import METHODS

    if not getattr(METHODS.get(method), "reports_progress", False):
        yield None
        return
    from tqdm import tqdm

    bar = None  # made at the first report, so that no idle bar shows while other work runs first

    def progress(step, fmax):
        nonlocal bar
        if bar is None:
            # mininterval 0: the observer is called only every PROGRESS_EVERY steps: every call redraws
            bar = tqdm(desc=method, unit="step", disable=None, leave=False, mininterval=0.0)
        bar.set_postfix_str(f"max|F| = {fmax:.2e}", refresh=False)
        bar.update(step - bar.n)
    try:
        yield progress
    finally:
        if bar is not None:
            bar.close()


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .solvers import METHODS

    p = _Parser(prog="agf-net", description="Active granular fluid model: sparse network solver.")
    p.add_argument("--version", action="version", version=f"agf-net {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    sub.required = True
    r = sub.add_parser("relax", help="mechanical equilibrium of a network file")
    r.add_argument("input", help="network file (.npz, the INTERFACES.md format)")
    r.add_argument("--out", required=True, help="network file to write, with 'stress' (replaced if it exists)")
    r.add_argument("--method", default="newton", metavar="METHOD",
                   help=f"{', '.join(sorted(METHODS))} (default newton); linear is one linear-response "
                        "step, an approximation with no fallback: exit 3 unless the step reaches --ftol "
                        "or --accept-approximate is given")
    r.add_argument("--accept-approximate", dest="accept_approximate", action="store_true",
                   help="write the result of an approximate method (linear) even where it is not an "
                        "equilibrium: a warning, exit 0, approximate = true and converged = false in the JSON")
    r.add_argument("--ftol", type=positive_float, default=1e-12,
                   help="convergence when max_i |F_i| <= FTOL (default 1e-12)")
    r.add_argument("--no-fallback", dest="fallback", action="store_false",
                   help="fail (exit 3) when an exact method does not converge, instead of trying "
                        "Newton continued while it progresses and then FIRE + Newton (said on "
                        "stderr and recorded in the JSON's 'fallbacks')")
    r.set_defaults(func=cmd_relax)
    for name, register in _EXTRA_COMMANDS:
        register(sub)
    return p


_EXTRA_COMMANDS: list = []


def extra_command(name):
    """Decorator used by other modules to add sub-commands (run, check, analyze, ...)."""

    def deco(register):
        _EXTRA_COMMANDS.append((name, register))
        return register

    return deco


def _load_extra_commands():
    import importlib

    for mod in ("agf_net.run_cli", "agf_net.reproduce", "agf_net.analysis_cli", "agf_net.check_cli",
                "agf_net.sweep"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """``warnings.showwarning`` of the command line: ``agf-net: warning: <message>``, one line."""
    print(f"agf-net: warning: {message}", file=sys.stderr if file is None else file)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that partial outputs are removed on the way out."""


def _terminate(signum, frame):
    raise Terminated()


def _on_sigterm(handler):
    """Install ``handler`` for SIGTERM where it has its default action (killing the process);
    return the previous one, or None when nothing was installed: off the main thread, where
    SIGTERM is ignored (inherited ``SIG_IGN``) or where a host program has its own handler."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    if handler is _terminate and signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return None
    return signal.signal(signal.SIGTERM, handler)


def main(argv=None) -> int:
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warning
    previous = _on_sigterm(_terminate)
    try:
        _load_extra_commands()  # inside the try: Ctrl-C while the modules import is exit 130 too
        parser = build_parser()
        args = parser.parse_args(argv)
        from .blas import single_threaded

        with single_threaded():  # results independent of the BLAS thread count (agf_net.blas)
            return args.func(args)
    except Terminated:
        print("agf-net: terminated", file=sys.stderr)
        return 143
    except InputError as exc:
        print(f"agf-net: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except ConvergenceError as exc:
        print(f"agf-net: not converged: {exc}", file=sys.stderr)
        return EXIT_CONVERGENCE
    except KeyboardInterrupt:
        print("agf-net: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # unwritable, missing or occupied paths (outputs are atomic: none left)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"agf-net: error: {where}{exc.strerror or exc.__class__.__name__}", file=sys.stderr)
        return EXIT_INPUT
    finally:
        warnings.showwarning = shown
        if previous is not None:
            _on_sigterm(previous)


def console() -> int:
    """The ``agf-net`` executable: :func:`main`, then no Ctrl-C traceback at interpreter exit.

    Once ``main`` has returned, its outputs are complete (or removed); an interrupt that
    arrives while the interpreter shuts down (joining tqdm's or Dask's threads) would
    only print a traceback, so it is ignored from then on.
    """
    import signal

    code = main()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return code


if __name__ == "__main__":  # pragma: no cover
    # ``python -m agf_net.cli``: the commands register on the module ``agf_net.cli``, which this
    # ``__main__`` copy is not; run that module's console
    from agf_net.cli import console as _console

    sys.exit(_console())
