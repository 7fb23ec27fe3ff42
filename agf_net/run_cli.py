"""``agf-net run``: one constriction run of the AGF model."""
from __future__ import annotations

import argparse

from .cli import EXIT_OK, extra_command, print_json


def _float(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _int(text):
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _int_list(text):
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of integers: {text!r}") from None


def _float_pair(text):
    try:
        values = [float(t) for t in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"not two comma-separated numbers LOW,HIGH: {text!r}")
    return values


FLAG_KEYS = {  # flag dest -> (section, key)
    "beta": ("activity", "beta"),
    "n_target": ("run", "n_target"),
    "seed": ("run", "seed"),
    "packing_seed": ("packing", "seed"),
    "particles": ("packing", "n"),
    "packing_window": ("packing", "energy_window"),
    "solver": ("run", "solver"),
    "ftol": ("run", "ftol"),
    "snapshots": ("run", "snapshots"),
    "constriction_factor": ("activity", "constriction_factor"),
    "boundary": ("network", "boundary"),
    "probability": ("activity", "probability"),
}


def overrides_from_args(args) -> dict:
    out: dict = {}
    for dest, (section, key) in FLAG_KEYS.items():
        value = getattr(args, dest, None)
        if value is not None:
            out.setdefault(section, {})[key] = value
    if getattr(args, "no_figures", False):
        out.setdefault("run", {})["figures"] = False
    if getattr(args, "no_trajectory", False):
        out.setdefault("run", {})["trajectory"] = False
    return out


def add_scene_flags(p, omit=()):
    """The scene-overriding flags; ``omit``: those a command fixes itself (it does not accept them)."""
    if "beta" not in omit:
        p.add_argument("--beta", type=_float, help="stress sensitivity beta (e.g. --beta=-1e4)")
    if "n_target" not in omit:
        p.add_argument("--n-target", dest="n_target", type=_int, help="stop at this many constricted disks")
    p.add_argument("--seed", type=_int, help="constriction randomness seed")
    p.add_argument("--packing-seed", dest="packing_seed", type=_int, help="packing seed")
    p.add_argument("--particles", type=_int, help="number of disks N")
    p.add_argument("--packing-window", dest="packing_window", type=_float_pair, metavar="LOW,HIGH",
                   help="energy window LOW <= E/N <= HIGH of the packing (default 1e-14,2e-14)")
    p.add_argument("--solver", help="equilibrium method (newton, fire, md, ...)")
    p.add_argument("--ftol", type=_float, help="tolerance on max_i |F_i|")
    if "snapshots" not in omit:
        p.add_argument("--snapshots", type=_int_list, help="comma-separated snapshot n values")
    p.add_argument("--constriction-factor", dest="constriction_factor", type=_float)
    p.add_argument("--boundary", choices=["periodic-x", "periodic-xy"])
    p.add_argument("--probability", choices=["paper", "floored"])


def cmd_run(args) -> int:
    from .rundir import execute
    from .scene import load_scene

    scene = load_scene(args.scene, overrides_from_args(args))
    result, summary = execute(scene, args.out, overwrite=args.overwrite, progress=not args.quiet)
    print(f"{summary['stop_reason']}: n = {summary['n']} after {summary['steps']} steps "
          f"({summary['idle_steps']} idle), {summary['equilibria']} equilibria in "
          f"{summary['timing']['protocol']:.2f} s ({summary['ms_per_equilibrium_step']:.2f} ms each); "
          f"total {summary['seconds']:.2f} s -> {args.out}")
    last = {k: summary[k] for k in ("stop_reason", "n", "steps", "idle_steps", "equilibria", "seconds",
                                    "ms_per_equilibrium_step")}
    last["out"] = str(args.out)
    print_json(last)
    return EXIT_OK


@extra_command("run")
def register(sub):
    p = sub.add_parser("run", help="one constriction run (default: the paper's scene)")
    p.add_argument("scene", nargs="?", default=None, help="scene TOML file")
    p.add_argument("--out", required=True, help="run directory to write")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing run directory (only one with summary.json: agf-net results)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", dest="no_figures", action="store_true")
    p.add_argument("--no-trajectory", dest="no_trajectory", action="store_true")
    add_scene_flags(p)
    p.set_defaults(func=cmd_run)
