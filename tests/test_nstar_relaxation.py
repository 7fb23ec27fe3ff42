"""validation/nstar_relaxation.py: n* with exact and loose (2021-rule) relaxation."""
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import ensemble  # noqa: E402
import nstar_relaxation as nr  # noqa: E402


def test_the_two_arms_relax_as_they_say_on_a_small_packing():
    rows = nr.packing_rows(7, n_disks=64, n_target=1)
    by = {r["arm"]: r for r in rows}
    assert set(by) == set(nr.ARMS)
    for r in rows:
        assert r["stop_reason"] == "n_target reached" and r["n_final"] >= 1 and r["equilibria"] >= 2
    # exact: every state the run proceeds from is an equilibrium to 1e-12 (recomputed, not reported)
    assert by["exact"]["residual_max"] <= 1e-12 and math.isnan(by["exact"]["md_steps_median"])
    # the 2021 rule: at least two windows of 1000 MD steps per state, and far from equilibrium
    assert by["md-2021"]["md_steps_median"] >= 2000 and by["md-2021"]["residual_median"] > 1e-8


def test_summary_pairs_packings_and_counts_runs_that_do_not_percolate():
    rows = []
    for s in range(1, 9):
        rows.append({"packing_seed": s, "arm": "exact", "n_star": 50.0 + s, "residual_median": 1e-14,
                     "md_steps_median": math.nan, "seconds": 1.0})
        late = math.nan if s == 8 else 80.0 + s  # packing 8 does not percolate with the loose arm
        rows.append({"packing_seed": s, "arm": "md-2021", "n_star": late, "residual_median": 3e-3,
                     "md_steps_median": 2000.0, "seconds": 100.0})
    s = nr.summary(rows)
    assert s["exact"]["percolated"] == 8 and s["md-2021"]["percolated"] == 7
    assert s["exact"]["median"] == pytest.approx(54.5)
    assert s["md-2021"]["median"] == pytest.approx(84.5)  # 81..87 and the censored 142
    assert s["paired"]["values"] == [30.0] * 7  # the mean: where both percolated
    # the sign test also counts packing 8, later with the loose arm (it did not percolate at all)
    assert s["paired"]["later"] == s["paired"]["sign_pairs"] == 8
    assert s["paired"]["sign_test_p"] == pytest.approx(2 * 0.5 ** 8)
    assert math.isnan(nr.sign_test([0.0, 0.0]))


def test_report_from_a_table_and_bad_arguments(tmp_path, capsys):
    rows = [{"packing_seed": s, "arm": a, "n_star": (60.0 if a == "exact" else 90.0) + s,
             "stop_reason": "n_target reached", "n_final": 141, "equilibria": 141,
             "residual_median": 1e-14, "residual_max": 1e-13, "md_steps_median": 2000.0, "seconds": 1.0}
            for s in (1, 2, 3) for a in nr.ARMS]
    path = tmp_path / "t.csv"
    ensemble.write_rows(rows, path, nr.FIELDS, digits=6)
    assert nr.main(["--report-only", "--csv", str(path), "--out-md", str(tmp_path / "r.md")]) == 0
    text = (tmp_path / "r.md").read_text()
    assert "3 packings" in text and "1: 61 / 91" in text and "mean 30.0 ± 0.0" in text
    assert nr.main(["--report-only", "--csv", str(tmp_path / "none.csv")]) == 2
    assert nr.main(["--packings", "1"]) == 2
    assert "no table" in capsys.readouterr().err
