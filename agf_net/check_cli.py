"""``agf-net check STATE.npz``: an external equilibrium against the Newton equilibrium."""
from __future__ import annotations

import argparse
import warnings

from .cli import EXIT_OK, extra_command, positive_float, print_json


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def cmd_check(args) -> int:
    from .check import check_equilibrium
    from .io import load_network

    net = load_network(args.state)
    r = check_equilibrium(net, ftol=args.ftol, top=args.top)
    for rec in r["fallbacks"]:
        warnings.warn(f"newton did not converge from the given state ({rec['failure']}); "
                      f"{rec['fallback']}: converged", RuntimeWarning, stacklevel=1)
    print(f"{args.state}: max|F| = {r['max_force_input']:.3e} as given; Newton equilibrium in "
          f"{r['newton_iterations']} iterations (energy {r['energy_input']:.12g} -> {r['energy_equilibrium']:.12g}) "
          f"moves disks by up to {r['max_displacement']:.3e} (disk {r['max_displacement_disk']}) "
          f"(rms {r['rms_displacement']:.3e}; {r['max_displacement_rigid']:.3e} without the "
          f"{r['mechanism_disks']} disks of its mechanisms, whose positions are not unique); stress "
          f"differs by up to {r['max_stress_diff']:.3e} (disk {r['max_stress_diff_disk']}; rms "
          f"{r['rms_stress_diff']:.3e}); "
          f"top-{r['top_k']} tensile {r['ranked']} "
          f"{'unchanged' if r['top_tensile_same'] else 'reordered'}, compressive "
          f"{'unchanged' if r['top_compressive_same'] else 'reordered'}: {r['verdict']}")
    if r["reference_is_input"]:
        print(f"(no finer equilibrium than the state itself was resolved: its max|F| is within the "
              f"reference tolerance {r['reference_ftol']:.1e}, so the differences above are 0 by "
              f"construction)")
    print_json(r)
    return EXIT_OK


@extra_command("check")
def register(sub):
    p = sub.add_parser("check", help="cross-check an externally computed equilibrium")
    p.add_argument("state", help="network file (.npz) of the state to check, e.g. an MD end point")
    p.add_argument("--ftol", type=positive_float, default=1e-12,
                   help="a state with max|F| <= FTOL is an equilibrium; the Newton equilibrium it is compared "
                        "with is resolved to min(FTOL, 1e-3 max|F|) (default 1e-12)")
    p.add_argument("--top", type=_positive_int, default=10, help="size of the tensile/compressive ranking compared (default 10)")
    p.set_defaults(func=cmd_check)
