"""validation/packing_modes_figure.py: index statistics of inertia tables, the figure, bad input."""
import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import packing_modes_figure as pm  # noqa: E402


def write(path, fields, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def tables(tmp_path):
    # N = 100: indices 0, 0, 1, 3 (P0 = 1/2); N = 200: 0, 2, 2, 5 (P0 = 1/4); N = 500: 4, 6 (none)
    idx = {100: [0, 0, 1, 3], 200: [0, 2, 2, 5], 500: [4, 6]}
    write(tmp_path / "i.csv", ["file", "n", "below_1e-10"],
          [{"file": f"s{k}", "n": n, "below_1e-10": i} for n, v in idx.items() for k, i in enumerate(v)])
    write(tmp_path / "m.csv", ["n", "eigenvalue", "participation"],
          [{"n": n, "eigenvalue": -1e-8 * (k + 1), "participation": 1 + 10 * k} for n in idx for k in range(3)])
    return idx


def test_index_statistics_and_the_exponential_fit(tmp_path):
    idx = tables(tmp_path)
    got = pm.indices_by_size(pm.read_rows(tmp_path / "i.csv", ("n", "below_1e-10")))
    assert list(got) == [100, 200, 500] and all(np.array_equal(got[n], sorted(v)) for n, v in idx.items())
    frac, n0 = pm.zero_fit(got)
    assert frac == {100: (2, 4), 200: (1, 4), 500: (0, 2)}
    # P0 = exp(-N / N0) holds exactly here: 1/2 at 100, 1/4 at 200, so N0 = 100 / ln 2
    assert n0 == pytest.approx(100 / math.log(2), rel=1e-12)
    assert pm.zero_fit({100: np.array([1, 2])})[1] is None  # no size with index 0: no fit


def test_figure_is_written_and_bad_input_exits_2(tmp_path, capsys):
    tables(tmp_path)
    out = tmp_path / "f.png"
    args = ["--inertia", str(tmp_path / "i.csv"), "--modes", str(tmp_path / "m.csv"), "--out", str(out)]
    assert pm.main(args) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "N0 = 144" in capsys.readouterr().out
    write(tmp_path / "bad.csv", ["n", "eigenvalue"], [{"n": 100, "eigenvalue": -1e-8}])
    out2 = tmp_path / "g.png"
    assert pm.main(["--inertia", str(tmp_path / "i.csv"), "--modes", str(tmp_path / "bad.csv"), "--out", str(out2)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("packing_modes_figure:") and "participation" in err and err.count("\n") == 1
    assert not out2.exists()
    assert pm.main(["--inertia", str(tmp_path / "nope.csv"), "--out", str(out2)]) == 2
    assert not out2.exists()
