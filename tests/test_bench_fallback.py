"""validation/bench_fallback.py: argument checks and the path where nothing needs a fallback (the
comparison itself takes minutes: FIRE's part)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import bench_fallback  # noqa: E402


def test_nothing_to_compare_writes_nothing(tmp_path, capsys):
    out = tmp_path / "f.csv"
    # the first large start of seed 0 converges within Newton's 100 iterations
    assert bench_fallback.main(["--starts", "1", "--no-compressed", "--out", str(out)]) == 0
    assert "nothing to compare" in capsys.readouterr().out and not out.exists()


def test_bad_arguments(tmp_path, capsys):
    out = tmp_path / "f.csv"
    assert bench_fallback.main(["--starts", "0", "--out", str(out)]) == 2
    assert "error" in capsys.readouterr().err and not out.exists()
