"""validation/window_claims.py: paired comparison of two claims ensembles."""
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import window_claims as wc  # noqa: E402
from claims import BETAS, METRICS  # noqa: E402


def write_table(path, shift=0.0, seeds=8):
    keys = [k for k, _ in METRICS] + ["branch_fraction"]  # real tables also hold the alias
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["run_id", "packing.seed", "activity.beta", "n_requested", "n_star"] + keys)
        w.writeheader()
        for s in range(1, seeds + 1):
            for beta in BETAS:
                for n in (50, 100, 141):
                    row = {"run_id": f"{s}-{beta}", "packing.seed": s, "activity.beta": beta, "n_requested": n,
                           "n_star": 100 + s}
                    for k in keys:  # per-seed value, the same in both tables up to the shift
                        row[k] = 0.1 * s + 0.01 * n + (shift if k == keys[0] and beta == BETAS[0] else 0.0)
                    w.writerow(row)


def test_identical_tables_differ_nowhere_and_a_shift_is_found(tmp_path):
    ref, same, shifted = tmp_path / "ref.csv", tmp_path / "same.csv", tmp_path / "shift.csv"
    write_table(ref)
    write_table(same)
    write_table(shifted, shift=0.5)
    out = tmp_path / "o.md"
    assert wc.main([str(same), "--reference", str(ref), "--out", str(out)]) == 0
    text = out.read_text()
    assert "0 of " in text and "CI excludes" not in text.split("|---|")[1]
    assert wc.main([str(shifted), "--reference", str(ref), "--out", str(out)]) == 0
    flagged = [ln for ln in out.read_text().splitlines() if "CI excludes 0" in ln]
    assert len(flagged) == 3 and all(ln.startswith("| 10000 |") for ln in flagged)  # n = 50, 100, 141
    assert "0.500" in flagged[0]


def test_unpaired_or_bad_tables_exit_2(tmp_path, capsys):
    ref, other = tmp_path / "ref.csv", tmp_path / "other.csv"
    write_table(ref)
    write_table(other, seeds=0)  # header only: nothing to pair
    out = tmp_path / "o.md"
    assert wc.main([str(other), "--reference", str(ref), "--out", str(out)]) == 2
    assert wc.main([str(tmp_path / "none.csv"), "--reference", str(ref), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("window_claims:") == 2 and not out.exists()


def test_chosen_snapshots_and_no_alias_double_count(tmp_path, capsys):
    ref, shifted = tmp_path / "ref.csv", tmp_path / "shift.csv"
    write_table(ref)
    write_table(shifted, shift=0.5)
    out = tmp_path / "o.md"
    assert wc.main([str(shifted), "--reference", str(ref), "--out", str(out), "--n", "100",
                    "--title", "N = 5000"]) == 0
    text = out.read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| 1") or ln.startswith("| -") or ln.startswith("| 0")]
    # one n, the metrics (the table's branch-fraction alias is not among them), plus n*, per beta
    assert "branch_fraction" not in [k for k, _ in METRICS]
    assert len(rows) == len(BETAS) * (len(METRICS) + 1)
    assert "branch fraction" not in text and "(N = 5000)" in text.splitlines()[0]
    assert sum("CI excludes 0" in ln for ln in rows) == 1 and "appear at 1 n" in text
    assert wc.main([str(shifted), "--reference", str(ref), "--out", str(tmp_path / "x.md"), "--n", "a,1"]) == 2
    assert capsys.readouterr().err.count("window_claims: --n") == 1 and not (tmp_path / "x.md").exists()


def test_one_packing_is_listed_without_intervals(tmp_path):
    ref, shifted = tmp_path / "ref.csv", tmp_path / "shift.csv"
    write_table(ref, seeds=1)
    write_table(shifted, shift=0.5, seeds=1)
    out = tmp_path / "o.md"
    assert wc.main([str(shifted), "--reference", str(ref), "--out", str(out), "--n", "50"]) == 0
    text = out.read_text()
    assert "Single pairs only: 30 differences" in text and "CI excludes" not in text
    assert "| 10000 | 50 | constricted neighbours of a constricted disk | 0.600 | 1.100 | 0.500 (one pair) |" in text
