"""validation/stress_claims.py: the Sec. IV.C stress statements over an ensemble."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import ensemble  # noqa: E402
import stress_claims as sc  # noqa: E402
from agf_net.mechanics import particle_stress  # noqa: E402


def test_middle_slope_is_the_slope_of_the_middle_part_in_any_order():
    rng = np.random.default_rng(0)
    v = 0.25 * np.arange(200.0) - 3.0
    assert sc.middle_slope(rng.permutation(v)) == pytest.approx(0.25, rel=1e-12)
    # the sorted pressures p = -sigma have the same middle slope (Figs. 7 and 8 compare slopes)
    assert sc.middle_slope(-v) == pytest.approx(0.25, rel=1e-12)
    # steep ends (the paper's "slope sharply increases near the ends") do not enter
    w = v.copy()
    w[:30] -= 50.0 * np.arange(30, 0, -1)
    w[-30:] += 50.0 * np.arange(1, 31)
    assert sc.middle_slope(w) == pytest.approx(0.25, rel=1e-12)
    assert sc.middle_slope(w, middle=1.0) > 2.0
    # too few values in the middle part: no slope
    assert math.isnan(sc.middle_slope(np.arange(12.0)))
    assert sc.middle_slope(np.arange(20.0)) == pytest.approx(1.0)


def test_rows_of_a_small_run_against_its_snapshots(net64):
    from dataclasses import replace

    from agf_net.run import run_protocol
    from agf_net.scene import load_scene

    L = net64.box.lengths[1]
    state = np.where((net64.pos[:, 1] > 0.25 * L) & (net64.pos[:, 1] < 0.75 * L), 1, 0).astype(np.int8)
    net = replace(net64, state=state)
    ns = [0, 5, 10]
    scene = load_scene(overrides={"packing": {"n": 64, "seed": 7}, "activity": {"beta": -1e4},
                                  "run": {"n_target": 10, "snapshots": [5, 10]}})
    res = run_protocol(net, scene)
    rows = sc.run_rows(7, -1e4, res, int(np.sum(state == 1)), ns)
    assert [r["n"] for r in rows] == ns
    for r in rows:
        fr = res.snapshots[r["n"]]
        s = particle_stress(fr.network)  # recomputed from the snapshot's network
        st = fr.network.state
        assert r["constricted_count"] == np.sum(st == 2) >= r["n"]
        c = s[st == 2]
        if c.size:
            assert r["constricted_min"] == pytest.approx(c.min(), abs=1e-12)
            assert r["constricted_max"] == pytest.approx(c.max(), abs=1e-12)
        assert r["active_max"] == pytest.approx(s[st == 1].max(), abs=1e-12)
        assert r["all_std"] == pytest.approx(np.std(s), abs=1e-12)
        # affected inactive disks and their distance to the active region, by brute force (periodic x)
        s0 = res.snapshots[0].stress
        moved = np.flatnonzero((st == 0) & (np.abs(fr.stress - s0) > sc.AFFECTED))
        others = np.flatnonzero(st != 0)
        d = fr.network.pos[moved][:, None, :] - fr.network.pos[others][None, :, :]
        Lx = fr.network.box.lengths[0]
        d[..., 0] -= Lx * np.round(d[..., 0] / Lx)
        near = np.hypot(d[..., 0], d[..., 1]).min(axis=1) <= sc.BORDER if moved.size else np.zeros(0, bool)
        assert r["inactive_affected"] == moved.size and r["inactive_affected_border"] == int(near.sum())
    assert any(r["inactive_affected"] > 0 for r in rows)  # the check above had something to check
    # the run-level tracks: over every equilibrium, not only the snapshots
    pmax = [-e["active"][0] for e in res.extremes]
    assert rows[0]["active_pmax_peak"] == max(pmax) and rows[0]["active_pmax_last"] == pmax[-1]
    assert rows[0]["n_active_pmax_peak"] == res.extremes[int(np.argmax(pmax))]["n"]


def synthetic(paper: bool, packings: int = 8):
    """Rows in which the paper's Sec. IV.C statements hold (``paper``) or are all broken."""
    rng = np.random.default_rng(1)
    rows = []
    for s in range(1, packings + 1):
        for beta in sc.BETAS:
            for n in sc.NS:
                jitter = 1 + 0.02 * rng.standard_normal()
                if paper:
                    slope = 0.01 * jitter if beta > 0 else 0.02 * jitter * 25 / max(n, 25)
                    pc = -0.05 * jitter  # constricted p_max: negative
                    pa = 0.3 * (1 - n / 141) * jitter  # active p_max: falls to zero
                    sa = 0.5 * jitter * (n / 70 if n <= 70 else (141 - n) / 71)  # rise and fall
                    cmax = (1.5 + n / 100) * jitter if beta > 0 else 0.6 * jitter
                    amax = sa if beta > 0 else 0.5 * jitter
                    std = 0.03 if n == 0 else 0.3 * jitter
                    aff, bord, imax, ip = 20, 18, (0.2 + n / 200) * jitter, 0.3 * min(n, 75) / 75 * jitter
                else:
                    slope = 0.01 * jitter if beta < 0 else 0.02 * jitter * 25 / max(n, 25)  # the other way round
                    pc = 0.4 * jitter
                    pa = 0.3 * jitter
                    sa = 0.5 * jitter
                    cmax = 1.0 * jitter if n % 50 else 1.2 * jitter
                    amax = cmax + 0.1
                    std = 0.03 * jitter
                    aff, bord, imax, ip = 150, 30, 0.2 * jitter, 0.3 * n / 75 * jitter
                rows.append({"packing_seed": s, "beta": beta, "n": n, "n_final": 141, "stop_reason": "n_target reached",
                             "constricted_slope": slope if n else math.nan, "active_slope": 0.002,
                             "constricted_min": -pc if n else math.nan, "active_min": -pa, "inactive_min": -ip,
                             "inactive_max": imax, "inactive_count": 250, "inactive_affected": aff,
                             "inactive_affected_border": bord,
                             "constricted_max": cmax if n else math.nan, "active_max": amax, "all_std": std,
                             "active_max_peak": 0.5 * jitter if paper else 0.5, "n_active_max_peak": 70 if paper else 0,
                             "active_max_last": 0.01 if paper else 0.5, "active_pmax_peak": 0.3,
                             "active_pmax_last": 0.0 if paper else 0.3})
    return rows


def test_verdicts_follow_the_numbers():
    good = sc.claims(synthetic(True))
    bad = sc.claims(synthetic(False))
    assert len(good) == len(bad) == 11
    assert all(c["verdict"].startswith("agrees") for c in good), [c["verdict"] for c in good]
    assert all(c["verdict"].startswith("does not agree") for c in bad), [c["verdict"] for c in bad]
    # 'both fall' only where both slopes do fall: here the 1e4 slope doubles and the -1e4 one stays
    rows = synthetic(True)
    for r in rows:
        if r["beta"] > 0 and r["n"]:
            r["constricted_slope"] = 0.01 * (2.0 if r["n"] >= 100 else 1.0)
        elif r["beta"] < 0 and r["n"]:
            r["constricted_slope"] = 0.02
    verdict = sc.claims(rows)[2]["verdict"]
    assert verdict == "does not agree", verdict


def test_report_and_figure_from_a_table(tmp_path):
    rows = synthetic(True, packings=3)
    path = tmp_path / "t.csv"
    for r in rows:
        r.update({k: math.nan for k in sc.FIELDS if k not in r})
        r["n_active_initial"] = 250
    ensemble.write_rows(rows, path, sc.FIELDS)
    assert sc.main(["--report-only", "--csv", str(path), "--out-md", str(tmp_path / "r.md"),
                    "--out-png", str(tmp_path / "r.png")]) == 0
    text = (tmp_path / "r.md").read_text()
    assert "3 packings" in text and text.count("| agrees") >= 5
    assert (tmp_path / "r.png").stat().st_size > 10_000


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert sc.main(["--report-only", "--csv", str(tmp_path / "none.csv")]) == 2
    assert sc.main(["--packings", "1"]) == 2
    err = capsys.readouterr().err
    assert "no table" in err and "--packings" in err
    # a --csv in a missing folder is refused before the ensemble runs, not after it
    assert sc.main(["--packings", "2", "--workers", "1", "--csv", str(tmp_path / "no" / "t.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "no").exists()
