"""validation/bench_fallback.py: argument checks and the path where nothing needs a fallback (the
comparison itself takes minutes: FIRE's part)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import bench_fallback  # noqa: E402


def test_nothing_to_compare_writes_nothing(tmp_path, capsys, monkeypatch):
    """Where every start converges within Newton's 100 iterations there is nothing to compare
    and no file.  The start is a built one (two bonded disks stretched by 0.1), whose Newton
    converges on any machine: a random start's iteration count depends on the BLAS kernels
    (the first large start of seed 0 converged on Haswell kernels, not on Sandybridge ones)."""
    from agf_net import Box, Network

    easy = Network([[1.0, 1.0], [2.1, 1.0]], [1.0, 1.0], [[0, 1]], Box([10.0, 10.0]))
    monkeypatch.setattr(bench_fallback, "starts", lambda args: iter([("two disks", easy)]))
    out = tmp_path / "f.csv"
    assert bench_fallback.main(["--starts", "1", "--no-compressed", "--out", str(out)]) == 0
    assert "nothing to compare" in capsys.readouterr().out and not out.exists()


def test_bad_arguments(tmp_path, capsys):
    out = tmp_path / "f.csv"
    assert bench_fallback.main(["--starts", "0", "--out", str(out)]) == 2
    assert "error" in capsys.readouterr().err and not out.exists()
