"""Regenerate the methods comparison in one command: stability map, then speed-accuracy chart.

Runs ``validation/stability_map.py`` (fixed work, a few minutes) and then
``validation/speed_accuracy.py`` with the rest of a total wall-clock budget
(default 19 minutes; the chart script orders its stages by priority, estimates
what it has to skip from same-configuration relaxations and says so in its CSV
notes).  Logs go to ``validation/_work/``; the outputs are the committed
``stability_map.{md,csv,png}`` and ``speed_accuracy.{csv,png,notes.txt}``.

Usage::

    .venv/bin/python validation/methods.py [--minutes 19]

Prints one line per stage and the total wall time; writes
``validation/methods_timing.csv``.
"""
from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
WORK = HERE / "_work"


def stage(name: str, argv: list, log: Path) -> float:
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        code = subprocess.call([sys.executable, str(HERE / name), *argv], stdout=fh, stderr=subprocess.STDOUT)
    seconds = time.perf_counter() - t0
    if code != 0:
        sys.exit(f"{name} failed (exit {code}); see {log}")
    print(f"{name:22s} {seconds:8.1f} s  (log: {log.relative_to(HERE.parent)})", flush=True)
    return seconds


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=19.0, help="total wall-clock budget")
    args = ap.parse_args(argv)
    if not args.minutes > 5:
        sys.exit("--minutes must exceed 5 (the stability map alone takes a few minutes)")
    WORK.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    rows = [("stability_map.py", stage("stability_map.py", [], WORK / "stability_map.log"))]
    left = 60.0 * args.minutes - (time.perf_counter() - t0) - 20.0  # margin for start-up and writing
    rows.append(("speed_accuracy.py", stage("speed_accuracy.py", ["--budget", f"{left:.0f}"],
                                            WORK / "speed_accuracy.log")))
    total = time.perf_counter() - t0
    print(f"{'total':22s} {total:8.1f} s  (budget {60 * args.minutes:.0f} s)")
    with open(HERE / "methods_timing.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["stage", "seconds", "budget_seconds", "date"])
        for name, sec in rows:
            w.writerow([name, f"{sec:.1f}", "", time.strftime("%Y-%m-%d %H:%M")])
        w.writerow(["total", f"{total:.1f}", f"{60 * args.minutes:.0f}", time.strftime("%Y-%m-%d %H:%M")])


if __name__ == "__main__":
    main()
