"""validation/packing_modes_figure.py: index statistics of inertia tables, the figure, bad input."""
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import packing_modes_figure as pm  # noqa: E402


def write(path, fields, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


RUNS = {  # (N, seed): the indices of its in-window states in trial order; 0 last = certified
    (100, 1): [3, 0], (100, 2): [1, 2, 0], (200, 1): [5, 4, 2, 0], (200, 3): [6, 7],
}


def tables(tmp_path):
    rows = []
    for (n, seed), idx in RUNS.items():
        for k, i in enumerate(idx):
            certified = i == 0 and k == len(idx) - 1
            rows.append({"file": f"n{n}_seed{seed}_trial{11 + k:02d}.npz", "n": n, "below_1e-10": i,
                         "kind": "jammed" if certified else "unstable"})
    write(tmp_path / "i.csv", ["file", "n", "kind", "below_1e-10"], rows)
    write(tmp_path / "m.csv", ["n", "eigenvalue", "participation"],
          [{"n": n, "eigenvalue": -1e-8 * (k + 1), "participation": 1 + 10 * k} for n in (100, 200) for k in range(3)])
    return rows


def test_indices_and_the_in_window_trials_of_each_run(tmp_path):
    rows = tables(tmp_path)
    got = pm.indices_by_size(rows)
    assert list(got) == [100, 200]
    np.testing.assert_array_equal(got[100], [0, 0, 1, 2, 3])
    np.testing.assert_array_equal(got[200], [0, 2, 4, 5, 6, 7])
    assert pm.in_window_trials(rows) == {100: [(1, 2, True), (2, 3, True)], 200: [(1, 4, True), (3, 2, False)]}


def test_figure_is_written_and_bad_input_exits_2(tmp_path, capsys):
    tables(tmp_path)
    out = tmp_path / "f.png"
    args = ["--inertia", str(tmp_path / "i.csv"), "--modes", str(tmp_path / "m.csv"), "--out", str(out)]
    assert pm.main(args) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "N = 200: 6 in-window states, 1 of index 0, mean index 4.0; 1 of 2 runs certified after [4]" \
        in capsys.readouterr().out
    write(tmp_path / "bad.csv", ["n", "eigenvalue"], [{"n": 100, "eigenvalue": -1e-8}])
    out2 = tmp_path / "g.png"
    assert pm.main(["--inertia", str(tmp_path / "i.csv"), "--modes", str(tmp_path / "bad.csv"), "--out", str(out2)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("packing_modes_figure:") and "participation" in err and err.count("\n") == 1
    write(tmp_path / "badname.csv", ["file", "n", "kind", "below_1e-10"],
          [{"file": "state.npz", "n": 100, "kind": "jammed", "below_1e-10": 0}])
    assert pm.main(["--inertia", str(tmp_path / "badname.csv"), "--modes", str(tmp_path / "m.csv"),
                    "--out", str(out2)]) == 2
    assert "not a checkpoint name" in capsys.readouterr().err
    assert pm.main(["--inertia", str(tmp_path / "nope.csv"), "--out", str(out2)]) == 2
    assert not out2.exists()
