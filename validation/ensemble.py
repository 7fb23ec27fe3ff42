"""What the ensemble scripts share (``stress_claims.py``, ``nstar_relaxation.py``): a function of
one packing seed run on a process pool, its rows in a tidy CSV with the wall time beside it
(``NAME.seconds``), and ``--report-only`` reading them back.
"""
from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path


def add_arguments(ap, csv_default: Path, packings: int = 20) -> None:
    """The common flags: ``--packings``, ``--workers``, ``--report-only``, ``--csv``."""
    ap.add_argument("--packings", type=int, default=packings, help="packing seeds 1..K")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--report-only", action="store_true", help="report from the committed CSV")
    ap.add_argument("--csv", type=Path, default=csv_default)


def rows_and_seconds(args, per_packing, fields, text_keys, name: str, digits: int = 10):
    """Run ``per_packing(seed)`` for seeds 1..``args.packings`` on ``args.workers`` processes and
    write the table, or read it back (``--report-only``).  Returns ``(rows, seconds)``, or None
    after a one-line message on stderr (bad arguments, no table): the caller exits 2."""
    if args.packings < 2 or args.workers < 1:
        print(f"{name}: --packings must be >= 2 and --workers >= 1", file=sys.stderr)
        return None
    seconds_file = args.csv.with_suffix(".seconds")
    if args.report_only:
        if not args.csv.is_file():
            print(f"{name}: no table {args.csv} (run without --report-only first)", file=sys.stderr)
            return None
        seconds = float(seconds_file.read_text().split()[0]) if seconds_file.is_file() else None
        return read_rows(args.csv, text_keys), seconds
    if not args.csv.parent.is_dir():  # found now, not after the whole ensemble has run
        print(f"{name}: the folder of --csv {args.csv} does not exist", file=sys.stderr)
        return None
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    t0 = time.perf_counter()
    seeds = list(range(1, args.packings + 1))
    rows = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for part in tqdm(pool.map(per_packing, seeds), total=len(seeds), desc="packings", unit="packing"):
            rows += part
    seconds = time.perf_counter() - t0
    write_rows(rows, args.csv, fields, digits)
    seconds_file.write_text(f"{seconds:.1f}\n")
    return read_rows(args.csv, text_keys), seconds


def write_rows(rows, path: Path, fields, digits: int = 10) -> None:
    """The rows as CSV (floats with ``digits`` significant digits), written atomically."""
    tmp = path.with_suffix(".csv.partial")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.{digits}g}" if isinstance(r[k], float) else r[k]) for k in fields})
    tmp.replace(path)


def read_rows(path: Path, text_keys=()) -> list[dict]:
    """The CSV back: ``text_keys`` as strings, every other value a float (empty or nan: nan)."""
    with open(path) as fh:
        return [{k: v if k in text_keys else (float(v) if v not in ("", "nan") else math.nan)
                 for k, v in r.items()} for r in csv.DictReader(fh)]
