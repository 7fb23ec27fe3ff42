"""validation/speed_accuracy.py --plot-only: the chart from the committed table, nothing run."""
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1] / "validation"
sys.path.insert(0, str(HERE))

import speed_accuracy as sa  # noqa: E402


def test_plot_only_from_the_committed_table(tmp_path, capsys):
    shutil.copy(HERE / "speed_accuracy.csv", tmp_path / "sa.csv")
    agg = sa.read_aggregates(tmp_path / "sa.csv")
    assert agg and {a["N"] for a in agg} <= {512, 5000}
    assert any(a["method"] == "newton" and a["tolerance"] == "1e-12" for a in agg)
    assert sa.main(["--plot-only", "--out", str(tmp_path / "sa")]) == 0
    assert (tmp_path / "sa.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "bad.csv").write_text("method,beta\nnewton,1e4\n")
    assert sa.main(["--plot-only", "--out", str(tmp_path / "bad")]) == 2
    assert "cannot read" in capsys.readouterr().err and not (tmp_path / "bad.png").exists()


def test_labels_at_one_point_are_stacked():
    placed = []
    offsets = [sa._stagger(placed, 0.57, 1.0, False) for _ in range(3)]
    assert offsets == [3, -6, -15]
    assert sa._stagger(placed, 50.0, 1.0, False) == 3  # two decades away: not near
