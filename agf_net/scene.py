"""Scenes: every parameter of an AGF run, validated, with the paper's defaults.

A scene is a TOML file with sections ``[packing]``, ``[network]``,
``[activity]`` and ``[run]``; every key is optional and defaults to the paper's
value (Sec. III).  Unknown sections or keys, wrong types, NaN/inf and
impossible values are refused with :class:`~agf_net.errors.InputError` naming
the key.  ``to_toml`` writes the fully resolved scene (enough to rerun).

Keys (type, default)
--------------------
[packing]
    n (int, 512) disks, 16 to 10**7; size_ratio (float, 1.1; 1 to 10); fraction_small (float, 0.5);
    seed (int, 1) packing seed; energy_window (two floats, [1e-14, 2e-14]): the
    window ``low <= E/N <= high`` of the packing's residual energy per disk
    (``1e-20 <= low < high <= 1e-3``; a wider or higher window trades how close to
    jamming the packing is for time, see ``validation/packing_window.md``);
    source (str, "") a network ``.npz`` or an
    initial-configuration ``.npz`` (``pos``, ``diam``, ``box``) to use instead
    of generating a packing; strip_center, strip_half_width (float, nan):
    cut the strip ``|y - y0| <= h`` of the source (periodic x, free y; nan = unset, the only
    non-finite value a scene accepts);
    first_relaxation (str, "newton", or "authors-md": the 2021 program's loose
    damped MD) for the first relaxation of a source that needs one
    (see :mod:`agf_net.sources`).
[network]
    bond_cutoff (float, 1.1) bonds for ``r <= cutoff * d_ij``;
    boundary (str, "periodic-x") or "periodic-xy";
    tether_width (float, 0.0): disks within this distance of the strip's top or
    bottom edge (by the first relaxed positions) are tethered to those
    positions with stiffness tether_k (float, 0.0, at most 1e6), as in the authors' 2021 code.
[activity]
    stripe (two floats, [0.25, 0.75]) active band as fractions of L, by the
    initial (packing) position; constriction_factor (float, 0.6; 0.01 <= f < 1: from about
    0.05 down the bonds between constricted partners, 1/f^2 stiffer, can put the forces' round-off
    above the default ftol 1e-12 (at 0.05 in about one 128-disk periodic-xy run of four); a run
    then stops with exit 3 and says so, with the ftol within reach: raise run.ftol, e.g. to
    1e-10); alpha (1.0);
    p (odd int, 3); beta (float, 1e4; |beta| <= 1e100); probability (str, "paper" = Eq. 7, or
    "floored" = the authors' 2021 code); stress_scale (float, 0.464676666):
    fixed normalisation of the floored variant; floor (float, 1.0) its cut;
    active_half_width (float, nan): if set, the active disks are those with
    ``|y - y0| <= active_half_width`` (y0 the strip centre) instead of the
    stripe fractions; active_by (str, "initial" or "relaxed"): which positions
    decide the active band (the authors' code uses the first relaxed ones).
[run]
    n_target (int, 100); snapshots (ints, [25, 50, 100]); seed (int, 0)
    constriction randomness; solver (str, "newton"); ftol (float, 1e-12);
    max_steps (int, 10**9; at most 10**15) protocol steps including idle ones;
    trajectory (bool, true) write ``trajectory.gsd``; figures (bool, true);
    certify_every_end (bool, false): Newton certifies every equilibrium by a
    factorisation at it (about 50 % more time on the authors' 2021 scene), instead of
    only where its last factorisation cannot stand for it; for networks with exact
    mirror symmetries, e.g. lattices given as ``packing.source``, where the cheap rule
    can miss a saddle (``agf_net.solvers.newton``, "Certificate").
"""
from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

from .errors import InputError, TargetError

DEFAULTS = {
    "packing": {"n": 512, "size_ratio": 1.1, "fraction_small": 0.5, "seed": 1,
                "energy_window": [1e-14, 2e-14], "source": "",
                "strip_center": math.nan, "strip_half_width": math.nan, "first_relaxation": "newton"},
    "network": {"bond_cutoff": 1.1, "boundary": "periodic-x", "tether_width": 0.0, "tether_k": 0.0},
    "activity": {"stripe": [0.25, 0.75], "constriction_factor": 0.6, "alpha": 1.0, "p": 3,
                 "beta": 1e4, "probability": "paper", "stress_scale": 0.464676666, "floor": 1.0,
                 "active_half_width": math.nan, "active_by": "initial"},
    "run": {"n_target": 100, "snapshots": [25, 50, 100], "seed": 0, "solver": "newton",
            "ftol": 1e-12, "max_steps": 10**9, "trajectory": True, "figures": True,
            "certify_every_end": False},
}
MAX_DISKS = 10**7  # packing.n: far beyond what a packing can be made of in hours here
MAX_WINDOW = 1e-3  # packing.energy_window: above ~1e-3 eps per disk a state is compressed, not "just jammed"
MAX_BETA = 1e100  # |activity.beta|: (1 + |beta|) N_A must stay finite in Eq. (7)
MIN_WINDOW = 1e-20  # packing.energy_window: contact forces ~ sqrt(E/N) must stay far above the ftol ~1e-13
MAX_SIZE_RATIO = 10.0  # packing.size_ratio: generous; from ~6.5 on a small disk fits the gap of 3 large ones
MIN_CONSTRICTION = 0.01  # activity.constriction_factor: two constricted partners' bond is 1/f^2 stiffer
MAX_TETHER_K = 1e6  # network.tether_k: 10^6 bond stiffnesses (1e300 overflowed the Hessian: exit 3)
MAX_STEPS = 10**15  # run.max_steps: far beyond any run, below numpy's int64 geometric draws
NAN_OK = {("packing", "strip_center"), ("packing", "strip_half_width"),
          ("activity", "active_half_width")}
CHOICES = {("network", "boundary"): ("periodic-x", "periodic-xy"),
           ("activity", "probability"): ("paper", "floored"),
           ("activity", "active_by"): ("initial", "relaxed"),
           ("packing", "first_relaxation"): ("newton", "authors-md")}


def run_solver_names() -> list:
    """The values of ``run.solver``: every registered minimiser and the linear-elastic variant."""
    from .solvers import METHODS

    return sorted(set(METHODS) | {"linear-elastic"})


def default_scene() -> dict:
    return copy.deepcopy(DEFAULTS)


def _type_ok(default, value) -> bool:
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, list):
        return isinstance(value, list)
    return False


def _typename(default) -> str:
    if isinstance(default, list):
        return "a list"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}[type(default)]


def merge(scene: dict, overrides: dict) -> dict:
    """Return ``scene`` updated with ``overrides`` ({section: {key: value}}), type-checked."""
    out = copy.deepcopy(scene)
    for section, values in overrides.items():
        if section not in DEFAULTS:
            raise InputError(f"unknown scene section [{section}]; known: {', '.join(DEFAULTS)}")
        if not isinstance(values, dict):
            raise InputError(f"[{section}] must be a table")
        for key, value in values.items():
            if key not in DEFAULTS[section]:
                raise InputError(f"unknown key '{section}.{key}'")
            default = DEFAULTS[section][key]
            if not _type_ok(default, value):
                raise InputError(f"'{section}.{key}' must be {_typename(default)}, got {value!r}")
            if isinstance(default, float):
                value = _as_float(value, f"{section}.{key}")
            out[section][key] = value
    return out


def _as_float(value, name: str) -> float:
    """``float(value)``; InputError naming the key for an integer beyond double precision's range."""
    try:
        return float(value)
    except OverflowError:
        digits = int(value.bit_length() * 0.30103) + 1  # (str() of a huge int is itself limited)
        raise InputError(f"'{name}' must be finite, got an integer of about {digits} digits") from None


def _utf8(text: str) -> bool:
    """Whether ``text`` is encodable as UTF-8: not if it holds a lone surrogate, as a file name
    of undecodable bytes does (Python's ``surrogateescape``)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def validate(scene: dict) -> dict:
    """Check values; return the scene (with floats normalised). Raises InputError naming the key."""
    for section, values in scene.items():
        for key, value in values.items():
            nums = value if isinstance(value, list) else [value]
            for v in nums:
                if isinstance(v, str) and not _utf8(v):
                    raise InputError(f"'{section}.{key}' is not valid UTF-8 text (got {v!r}), so scene.toml "
                                     "could not record it: rename the file or folder")
                if isinstance(v, float) and math.isinf(v):
                    unset = " (or nan: unset)" if (section, key) in NAN_OK else ""
                    raise InputError(f"'{section}.{key}' must be finite{unset}, got {v}")
                if isinstance(v, float) and math.isnan(v) and (section, key) not in NAN_OK:
                    raise InputError(f"'{section}.{key}' must be finite, got {v}")
            if (section, key) in CHOICES and value not in CHOICES[(section, key)]:
                raise InputError(f"'{section}.{key}' must be one of {', '.join(CHOICES[(section, key)])}, "
                                 f"got {value!r}")
    pk, nw, ac, rn = scene["packing"], scene["network"], scene["activity"], scene["run"]
    if not pk["source"] and not 16 <= pk["n"] <= MAX_DISKS:
        raise InputError(f"'packing.n' must be in [16, {MAX_DISKS}], got {pk['n']}")
    if not 1.0 <= pk["size_ratio"] <= MAX_SIZE_RATIO:
        raise InputError(f"'packing.size_ratio' must be in [1, {MAX_SIZE_RATIO:g}], got {pk['size_ratio']}")
    if not 0.0 <= pk["fraction_small"] <= 1.0 or (pk["size_ratio"] != 1.0 and pk["fraction_small"] in (0.0, 1.0)):
        raise InputError(f"'packing.fraction_small' must be in (0, 1) (or [0, 1] when size_ratio = 1), "
                         f"got {pk['fraction_small']}")
    if pk["seed"] < 0:
        raise InputError(f"'packing.seed' must be >= 0, got {pk['seed']}")
    pk["energy_window"] = _number_pair(pk["energy_window"], "packing.energy_window")
    low, high = pk["energy_window"]
    if not MIN_WINDOW <= low < high <= MAX_WINDOW:
        raise InputError(f"'packing.energy_window' must satisfy {MIN_WINDOW:g} <= low < high <= {MAX_WINDOW:g}, "
                         f"got {pk['energy_window']!r}")
    if math.isfinite(pk["strip_half_width"]) != math.isfinite(pk["strip_center"]):
        raise InputError("'packing.strip_center' and 'packing.strip_half_width' go together")
    if math.isfinite(pk["strip_half_width"]) and pk["strip_half_width"] <= 0:
        raise InputError(f"'packing.strip_half_width' must be positive, got {pk['strip_half_width']}")
    if not pk["source"]:
        for sec, key, unset in (("packing", "strip_center", math.isnan(pk["strip_center"])),
                                ("network", "tether_width", nw["tether_width"] == 0),
                                ("activity", "active_half_width", math.isnan(ac["active_half_width"])),
                                ("activity", "active_by", ac["active_by"] == "initial")):
            if not unset:
                raise InputError(f"'{sec}.{key}' needs 'packing.source' (a strip cut from a file)")
    if nw["tether_width"] < 0 or nw["tether_k"] < 0:
        raise InputError("'network.tether_width' and 'network.tether_k' must be >= 0")
    if nw["tether_k"] > MAX_TETHER_K:
        raise InputError(f"'network.tether_k' must be at most {MAX_TETHER_K:g} (the bonds' stiffness is "
                         f"about 1; stiffer tethers are clamps), got {nw['tether_k']:g}")
    if (nw["tether_width"] > 0) != (nw["tether_k"] > 0):
        raise InputError("'network.tether_width' and 'network.tether_k' must both be set (> 0) or both 0")
    if math.isfinite(ac["active_half_width"]) and ac["active_half_width"] <= 0:
        raise InputError(f"'activity.active_half_width' must be positive, got {ac['active_half_width']}")
    if not 1.0 <= nw["bond_cutoff"] < 2.0:
        raise InputError(f"'network.bond_cutoff' must be in [1, 2), got {nw['bond_cutoff']}")
    ac["stripe"] = _number_pair(ac["stripe"], "activity.stripe")
    lo, hi = ac["stripe"]
    if not (0.0 <= lo < hi <= 1.0):
        raise InputError(f"'activity.stripe' must satisfy 0 <= low < high <= 1, got {ac['stripe']!r}")
    if not MIN_CONSTRICTION <= ac["constriction_factor"] < 1.0:
        raise InputError(f"'activity.constriction_factor' must be in [{MIN_CONSTRICTION:g}, 1), "
                         f"got {ac['constriction_factor']}")
    if not ac["alpha"] > 0:
        raise InputError(f"'activity.alpha' must be > 0, got {ac['alpha']}")
    if ac["p"] < 1 or ac["p"] % 2 == 0:
        raise InputError(f"'activity.p' must be a positive odd integer, got {ac['p']}")
    if not abs(ac["beta"]) <= MAX_BETA:
        raise InputError(f"'activity.beta' must satisfy |beta| <= {MAX_BETA:g} (beyond that, Eq. 7 is "
                         f"its |beta| -> infinity limit to double precision), got {ac['beta']}")
    if ac["probability"] == "floored" and ac["beta"] <= -1:
        raise InputError(f"'activity.beta' must be > -1 for the floored probability, got {ac['beta']}")
    if not ac["stress_scale"] > 0:
        raise InputError(f"'activity.stress_scale' must be > 0, got {ac['stress_scale']}")
    if rn["n_target"] < 1:
        raise InputError(f"'run.n_target' must be at least 1, got {rn['n_target']}")
    if not scene["packing"]["source"] and rn["n_target"] > scene["packing"]["n"]:
        # (the active count, known only once the packing is made, is checked then)
        raise TargetError(f"'run.n_target' = {rn['n_target']} exceeds the {scene['packing']['n']} disks",
                          scene["packing"]["n"], "disks")
    snaps = rn["snapshots"]
    if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in snaps):
        raise InputError(f"'run.snapshots' must be non-negative integers, got {snaps!r}")
    rn["snapshots"] = sorted(set(snaps))
    if rn["seed"] < 0:
        raise InputError(f"'run.seed' must be >= 0, got {rn['seed']}")
    if not rn["ftol"] > 0:
        raise InputError(f"'run.ftol' must be > 0, got {rn['ftol']}")
    if not 1 <= rn["max_steps"] <= MAX_STEPS:
        raise InputError(f"'run.max_steps' must be in [1, 10**15], got {rn['max_steps']}")
    run_solvers = run_solver_names()
    if rn["solver"] not in run_solvers:
        raise InputError(f"'run.solver' must be one of {', '.join(run_solvers)}, got {rn['solver']!r}")
    return scene


def _number_pair(value, name: str) -> list:
    """``[low, high]`` as two floats; InputError naming the key if it is not two numbers."""
    if len(value) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise InputError(f"'{name}' must be two numbers [low, high], got {value!r}")
    return [_as_float(value[0], name), _as_float(value[1], name)]


def read_toml(path, kind: str = "scene") -> dict:
    """Parse a TOML file; InputError (one line) if it is missing or not TOML."""
    if str(path).strip() == "":
        raise InputError(f"the {kind} file name is empty")
    path = Path(path)
    if not path.exists():
        raise InputError(f"{kind} file {path} does not exist")
    if not path.is_file():
        raise InputError(f"{kind} file {path} is not a regular file")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError) as exc:
        # ValueError: an integer beyond Python's 4300-digit conversion limit
        raise InputError(f"{kind} file {path} is not valid TOML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise InputError(f"{kind} file {path} is not valid TOML: nested too deeply") from None


def load_scene(path=None, overrides: dict | None = None) -> dict:
    """Defaults, then the file at ``path`` (if any), then ``overrides``; validated."""
    scene = default_scene()
    if path is not None:
        data = read_toml(path, "scene")
        path = Path(path)
        scene = merge(scene, data)
        src = scene["packing"]["source"]
        if src and not Path(src).is_absolute():  # relative to the scene file
            scene["packing"]["source"] = str((path.parent / src).resolve())
    if overrides:
        scene = merge(scene, overrides)
    return validate(scene)


_TOML_ESCAPES = {"\\": "\\\\", '"': '\\"', "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_char(c: str) -> str:
    """``c`` as it may stand in a TOML basic string: control characters escaped (a raw tab or
    newline in ``packing.source`` made the written scene.toml unreadable)."""
    if c in _TOML_ESCAPES:
        return _TOML_ESCAPES[c]
    return c if c.isprintable() else f"\\u{ord(c):04x}" if ord(c) < 0x10000 else f"\\U{ord(c):08x}"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v)
    if isinstance(v, str):
        return '"' + "".join(_toml_char(c) for c in v) + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def to_toml(scene: dict) -> str:
    lines = ["# agf-net scene, fully resolved (every parameter, defaults included)"]
    for section in DEFAULTS:
        lines.append(f"\n[{section}]")
        for key in DEFAULTS[section]:
            lines.append(f"{key} = {_toml_value(scene[section][key])}")
    return "\n".join(lines) + "\n"
