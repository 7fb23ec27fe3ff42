"""validation/bench_memory.py: memory per size from fresh processes (a cheap run at N = 512)."""
import csv
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import bench_memory  # noqa: E402

pytestmark = pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc")


def test_n512_row(tmp_path, capsys):
    out = tmp_path / "m.csv"
    assert bench_memory.main(["--sizes", "512", "--tile", "", "--repeats", "1", "--out", str(out)]) == 0
    with open(out) as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["N"] == "512" and int(row["dofs"]) == 1022
    factor = float(row["factor_mb"])
    # the factor of the pinned 1022 x 1022 Hessian: more entries than its lower triangle, fewer
    # than a dense triangle; the solver keeps at least the factor resident
    assert 7000 < int(row["factor_nnz"]) < 1022 * 1023 // 2
    assert factor <= float(row["kept_mb"]) < 100 and 0 < float(row["rss_imports_mb"])
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("args", [["--repeats", "0"], ["--sizes", "512,5000", "--packing", "x.npz"]])
def test_bad_arguments(args, tmp_path, capsys):
    assert bench_memory.main(args + ["--out", str(tmp_path / "m.csv")]) == 2
    assert not (tmp_path / "m.csv").exists() and capsys.readouterr().err.startswith("bench_memory:")
