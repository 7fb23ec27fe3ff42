"""``agf-net run``: one constriction run of the AGF model."""
from __future__ import annotations

import argparse
import warnings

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
    from .scene import DEFAULTS, run_solver_names

    d = DEFAULTS
    if "beta" not in omit:
        p.add_argument("--beta", type=_float, help="stress sensitivity beta of Eq. (7); negative values as "
                       f"--beta -1e4 or --beta=-1e4 (scene default {d['activity']['beta']:g})")
    if "n_target" not in omit:
        p.add_argument("--n-target", dest="n_target", type=_int,
                       help=f"stop at this many constricted disks (default {d['run']['n_target']})")
    p.add_argument("--seed", type=_int, help=f"constriction randomness seed (default {d['run']['seed']})")
    p.add_argument("--packing-seed", dest="packing_seed", type=_int,
                   help=f"packing seed (default {d['packing']['seed']})")
    p.add_argument("--particles", type=_int, help=f"number of disks N (default {d['packing']['n']})")
    p.add_argument("--packing-window", dest="packing_window", type=_float_pair, metavar="LOW,HIGH",
                   help="energy window LOW <= E/N <= HIGH of the packing (default %g,%g)"
                        % tuple(d["packing"]["energy_window"]))
    p.add_argument("--solver", metavar="METHOD", help=f"equilibrium method: {', '.join(run_solver_names())} "
                   f"(default {d['run']['solver']}; linear and linear-elastic are approximate)")
    p.add_argument("--ftol", type=_float, help=f"tolerance on max_i |F_i| (default {d['run']['ftol']:g})")
    if "snapshots" not in omit:
        p.add_argument("--snapshots", type=_int_list, metavar="N1,N2,...",
                       help="snapshot n values (default %s; n = 0 and the last state are always "
                            "written; values above --n-target are never reached)"
                            % ",".join(str(v) for v in d["run"]["snapshots"]))
    p.add_argument("--constriction-factor", dest="constriction_factor", type=_float,
                   help=f"d -> factor * d on constriction, in (0, 1) (default {d['activity']['constriction_factor']:g})")
    p.add_argument("--boundary", choices=["periodic-x", "periodic-xy"],
                   help=f"network geometry (default {d['network']['boundary']})")
    p.add_argument("--probability", choices=["paper", "floored"],
                   help="constriction probability: Eq. (7) of the paper, or the 2021 code's floored "
                        f"variant (default {d['activity']['probability']})")


def cmd_run(args) -> int:
    from .rundir import execute
    from .scene import load_scene

    scene = load_scene(args.scene, overrides_from_args(args))
    beyond = [s for s in (args.snapshots or ()) if s > scene["run"]["n_target"]]
    if beyond:  # asked for on the command line, and never reached: said (the defaults are not)
        warnings.warn(f"--snapshots {', '.join(map(str, beyond))} lie beyond n_target = "
                      f"{scene['run']['n_target']} and are not taken", UserWarning, stacklevel=1)
    result, summary = execute(scene, args.out, overwrite=args.overwrite, progress=not args.quiet)
    if summary.get("approximate"):  # said, as relax says it (exit 0: the method was asked for)
        sv = summary["solver"]
        worst = (f"; full-model max|F| up to {sv['residual_max_force_max']:.2e} over {sv['residual_states']} "
                 f"of its states" if "residual_max_force_max" in sv else "")
        warnings.warn(f"--solver {sv['method']} is approximate: the run's states are not relaxed to ftol "
                      f"{sv['ftol']:g}{worst}", RuntimeWarning, stacklevel=1)
    print(f"{summary['stop_reason']}: n = {summary['n']} after {summary['steps']} steps "
          f"({summary['idle_steps']} idle), {summary['equilibria']} equilibria in "
          f"{summary['timing']['protocol']:.2f} s ({summary['ms_per_equilibrium_step']:.2f} ms each); "
          f"total {summary['seconds']:.2f} s -> {args.out}")
    last = {k: summary[k] for k in ("stop_reason", "n", "steps", "idle_steps", "equilibria", "seconds",
                                    "ms_per_equilibrium_step", "approximate")}
    last["out"] = str(args.out)
    print_json(last)
    return EXIT_OK


@extra_command("run")
def register(sub):
    p = sub.add_parser("run", help="one constriction run (default: the paper's scene)",
                       description="One constriction run. Flags override the scene file; the defaults "
                                   "shown are those of the paper's scene (agf_net/scene.py documents "
                                   "every key).")
    p.add_argument("scene", nargs="?", default=None, help="scene TOML file")
    p.add_argument("--out", required=True, help="run directory to write")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing run directory (only one with summary.json: agf-net results)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", dest="no_figures", action="store_true", help="write no figures/*.png")
    p.add_argument("--no-trajectory", dest="no_trajectory", action="store_true",
                   help="write no trajectory.gsd")
    add_scene_flags(p)
    p.set_defaults(func=cmd_run)
