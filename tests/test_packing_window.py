"""validation/packing_window.py: cost, certificate and bond network of the trials of a packing run."""
import csv
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

pytest.importorskip("sksparse.cholmod")

import packing_window as pw  # noqa: E402
from conftest import brute_force_bonds  # noqa: E402


@pytest.fixture(scope="module")
def run64(tmp_path_factory):
    from agf_net.packing import jammed_packing
    from bench_packing import checkpointer

    d = tmp_path_factory.mktemp("ck64")
    p = jammed_packing(64, np.random.default_rng(7), observer=checkpointer(d, 64, 7))
    assert p.converged
    return d, sorted(d.glob("*.npz")), p


def test_trials_against_the_window_state(run64, tmp_path):
    d, files, p = run64
    assert len(files) >= 2  # several trials, else nothing is compared
    out, fig = tmp_path / "w.csv", tmp_path / "w.png"
    assert pw.main([str(f) for f in files] + ["--reference", str(files[-1]), "--out", str(out),
                                                 "--figure", str(fig)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == len(files) and fig.stat().st_size > 0
    last = rows[-1]
    assert last["certified"] == "True" and float(last["bond_difference"]) == 0.0
    assert 1e-14 <= float(last["energy_per_disk"]) <= 2e-14
    cum = [float(r["cumulative_seconds"]) for r in rows]
    assert cum == sorted(cum)
    # the bond counts against an independent all-pairs computation, for every trial
    for f, r in zip(files, rows):
        pos, diam, box, _ = pw.load_state(f)
        ref = brute_force_bonds(*pw.load_state(files[-1])[:2], box.lengths) if f == files[0] else ref
        mine = brute_force_bonds(pos, diam, box.lengths)
        assert int(r["bonds"]) == len(mine)
        assert (int(r["bonds_missing"]), int(r["bonds_extra"])) == (len(ref - mine), len(mine - ref))


def test_reference_only_for_its_own_size_and_seed(run64, tmp_path):
    d, files, _ = run64
    other = tmp_path / "n64_seed8_trial01.npz"  # the same state under another seed's name
    other.write_bytes(files[0].read_bytes())
    out = tmp_path / "w.csv"
    assert pw.main([str(files[0]), str(other), "--reference", str(files[-1]), "--out", str(out),
                    "--figure", str(tmp_path / "w.png")]) == 0
    rows = list(csv.DictReader(out.open()))
    assert rows[0]["bond_difference"] != "" and rows[1]["bond_difference"] == ""
    assert pw.run_key(other, 64) == (64, 8) and pw.run_key(tmp_path / "x.npz", 64) == (64, None)


def test_compare_bonds_counts_both_ways():
    assert pw.compare_bonds(np.array([1, 2, 5]), np.array([2, 3, 5, 7])) == (2, 1)


def test_resumed_trial_stops_the_clock():
    rows = [{"run": "a", "trial": k, "seconds": s} for k, s in ((1, 10.0), (2, 5.0), (3, "resumed"), (4, 7.0))]
    rows.append({"run": "b", "trial": 1, "seconds": 2.0})
    pw.add_cumulative(rows)
    assert [r["cumulative_seconds"] for r in rows] == [10.0, 15.0, "", "", 2.0]


def test_bad_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a checkpoint")
    out = tmp_path / "x.csv"
    assert pw.main([str(bad), "--out", str(out), "--figure", str(tmp_path / "x.png")]) == 2
    assert "packing_window:" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "x.png").exists()


def test_plot_only_redraws_from_the_table(run64, tmp_path, capsys):
    """--plot-only draws the figure from a table the script wrote (no checkpoints), the same rows;
    a damaged table exits 2 with one line and draws nothing."""
    out, fig = tmp_path / "w.csv", tmp_path / "w.png"
    _, files, _ = run64
    assert pw.main([*map(str, files), "--out", str(out), "--figure", str(tmp_path / "first.png")]) == 0
    assert pw.main(["--plot-only", "--out", str(out), "--figure", str(fig)]) == 0
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = pw.read_table(out)
    assert [r["certified"] for r in rows] == [r["certified"] == "True" for r in csv.DictReader(open(out))]
    bad = tmp_path / "bad.csv"
    bad.write_text(out.read_text().replace("True", "maybe", 1).replace("False", "maybe", 1))
    capsys.readouterr()
    assert pw.main(["--plot-only", "--out", str(bad), "--figure", str(tmp_path / "no.png")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1 and not (tmp_path / "no.png").exists()
    assert pw.main(["--out", str(out)]) == 2
