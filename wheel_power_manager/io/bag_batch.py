"""``--jobs N``: replay several bags separately, N processes at a time, and merge their
reports into one.

Each bag is its own drive: its own output bag and report under ``OUT/<bag name>/``; the
merged totals, wheel slips and mobility events go to ``OUT/summary.csv`` (and friends).
A bag that fails is reported in the merged notes; the others still count.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from ..errors import BagError, WpmError
from ..replay.report import ReplayReport, merge_reports, write_summary_csv
from .bag_replay import ReplayOptions, ReplayRun, run_replay


def bag_name(path: str) -> str:
    return Path(path).name.split(".")[0] or Path(path).name


def _one(opts: ReplayOptions) -> ReplayRun | str:
    try:
        return run_replay(opts)
    except WpmError as exc:
        return str(exc)


def run_batch(opts: ReplayOptions, *, jobs: int,
              out_dir: Path | None = None) -> tuple[ReplayReport, list[ReplayRun]]:
    """Replay every bag of ``opts.bags`` on its own; returns (merged report, runs in order)."""
    if jobs < 1:
        raise BagError("--jobs must be >= 1")
    names = [bag_name(b) for b in opts.bags]
    if len(set(names)) != len(names):
        raise BagError(f"--jobs needs bags with distinct names, got {names}")
    per_bag = [replace(opts, bags=(b,), name=n, progress=False,
                       out_dir=str(out_dir / n) if out_dir is not None else None)
               for b, n in zip(opts.bags, names, strict=True)]
    if jobs == 1 or len(per_bag) == 1:
        results = [_one(o) for o in per_bag]
    else:
        # spawn: a clean interpreter per worker (no inherited threads, locks or DDS state)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(jobs, len(per_bag)), mp_context=ctx) as ex:
            results = list(ex.map(_one, per_bag))
    runs = [r for r in results if isinstance(r, ReplayRun)]
    failed = [f"{n}: failed: {r}" for n, r in zip(names, results, strict=True)
              if isinstance(r, str)]
    if not runs:
        raise BagError("every bag failed: " + "; ".join(failed))
    merged = merge_reports([r.report for r in runs],
                           name=f"{len(runs)} bags ({', '.join(r.report.name for r in runs)})")
    if failed:
        merged = replace(merged, notes=merged.notes + tuple(failed),
                         stopped_early=merged.stopped_early or "; ".join(failed))
    if out_dir is not None:
        files = write_summary_csv(merged, out_dir)
        merged = replace(merged, files=tuple(str(f) for f in files))
    return merged, runs
