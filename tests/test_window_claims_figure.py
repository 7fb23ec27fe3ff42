"""validation/window_claims_figure.py: curves of sweep tables, and refusal of bad input."""
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import window_claims_figure as wf  # noqa: E402
from claims import load_table  # noqa: E402


def write_table(path, n_disks=512, seeds=3):
    keys = [k for k, _ in wf.PANELS]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["packing.seed", "activity.beta", "n_requested", "n_disks"] + keys)
        w.writeheader()
        for s in range(1, seeds + 1):
            for beta in wf.BETAS:
                for n in (64, 128):
                    w.writerow({"packing.seed": s, "activity.beta": beta, "n_requested": n, "n_disks": n_disks,
                                **{k: s + n / 64 + (beta > 0) for k in keys}})


def test_curves_are_seed_means_against_the_active_fraction(tmp_path):
    write_table(tmp_path / "t.csv")
    c = wf.curves(load_table(tmp_path / "t.csv"), 1e4, "largest_fraction")
    np.testing.assert_allclose(c[:, 0], [64 / 256, 128 / 256])
    np.testing.assert_allclose(c[:, 1], [2 + 1 + 1, 2 + 2 + 1])  # mean seed 2, n/64, beta > 0
    assert np.all(c[:, 2] > 0)


def test_figure_is_written_and_bad_tables_exit_2(tmp_path, capsys):
    write_table(tmp_path / "a.csv")
    write_table(tmp_path / "b.csv", n_disks=5000)
    out = tmp_path / "f.png"
    assert wf.main(["--pair", "N = 512", str(tmp_path / "a.csv"), str(tmp_path / "a.csv"),
                    "--pair", "N = 5000", str(tmp_path / "b.csv"), str(tmp_path / "b.csv"), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    out2 = tmp_path / "g.png"
    for bad in ("bad.csv", "missing.csv"):
        assert wf.main(["--pair", "N", str(tmp_path / "a.csv"), str(tmp_path / bad), "--out", str(out2)]) == 2
    assert capsys.readouterr().err.count("window_claims_figure:") == 2 and not out2.exists()
