"""validation/fuzz_newton.py: its brute-force check against the package, and a short run."""
import csv
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import fuzz_newton  # noqa: E402
from agf_net import InputError, Network, build_bonds, mechanics as mech  # noqa: E402


def test_brute_force_check_agrees_with_the_package():
    """On the fuzz's own starts (periodic and free y, overlapping non-bonded pairs): the same
    max|F| and Hessian spectrum as agf_net's sparse mechanics, to round-off."""
    seen = 0
    for _, kind, pos, diam, box, cut in fuzz_newton.starts(4, 30):
        try:
            net = Network(pos, diam, build_bonds(pos, diam, box, cutoff=cut), box)
        except InputError:
            continue
        fmax, ev = fuzz_newton.check(net)
        _, F = mech.net_energy_forces(net)
        assert fmax == pytest.approx(mech.max_force(F), rel=1e-12, abs=1e-14)
        ref = np.linalg.eigvalsh(mech.hessian(net).toarray())
        np.testing.assert_allclose(ev, ref, atol=1e-10 * max(1.0, np.abs(ref).max()))
        seen += 1
    assert seen >= 20


def test_short_run_writes_both_tables(tmp_path, capsys):
    out_csv, out_md = tmp_path / "f.csv", tmp_path / "f.md"
    assert fuzz_newton.main(["--seeds", "1", "--trials", "40", "--large", "1", "--csv", str(out_csv), "--md", str(out_md)]) == 0
    with open(out_csv) as fh:
        rows = list(csv.DictReader(fh))
    assert {r["config"] for r in rows} == {"on", "off"}
    for r in rows:
        outcomes = sum(int(r[k]) for k in ("converged", "saddle", "iteration cap", "other failure"))
        assert outcomes == int(r["trials"]) and r["wrong"] == "0"
    assert sum(int(r["trials"]) for r in rows if r["config"] == "on") >= 36
    assert any(r["geometry"] == "overlapping-256" for r in rows)
    assert "| on |" in out_md.read_text() and "| off |" in capsys.readouterr().out


@pytest.mark.parametrize("args", [["--seeds", "a"], ["--trials", "0"], ["--large", "-1"]])
def test_bad_arguments(args, tmp_path, capsys):
    out = tmp_path / "f.csv"
    assert fuzz_newton.main(args + ["--csv", str(out), "--md", str(tmp_path / "f.md")]) == 2
    assert "error" in capsys.readouterr().err and not out.exists()


def test_short_run_without_cholmod_leaves_the_collinear_saddles(tmp_path):
    """``--backend scipy``: SuperLU's pivots give the negative-curvature steps too, so on the
    collinear starts "on" ends at fewer saddles than "off" (before, the two were the same)."""
    out_csv, out_md = tmp_path / "f.csv", tmp_path / "f.md"
    assert fuzz_newton.main(["--seeds", "0", "--trials", "60", "--large", "0", "--backend", "scipy",
                             "--csv", str(out_csv), "--md", str(out_md)]) == 0
    with open(out_csv) as fh:
        rows = {(r["geometry"], r["config"]): r for r in csv.DictReader(fh)}
    assert all(r["wrong"] == "0" for r in rows.values())
    on, off = rows[("collinear", "on")], rows[("collinear", "off")]
    assert int(off["saddle"]) >= 3 and int(on["saddle"]) < int(off["saddle"])
    assert "--backend scipy" in out_md.read_text().splitlines()[0]
