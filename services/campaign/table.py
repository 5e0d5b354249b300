"""The results table: one row per run, in the campaign's point order, written as Parquet and
CSV. Columns: ``point`` (the index), ``run_id``, ``status`` (ok / failed / pending),
``error``, one column per axis (named by its path; a list value as JSON text), one per
recorded figure, and ``wall_s`` (the run's wall time)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from services.campaign.figures import WALL_TIME_FIGURES
from services.campaign.runspec import RunSpec

FIXED = ("point", "run_id", "status", "error")


def _cell(v: Any) -> Any:
    return json.dumps(v) if isinstance(v, list | dict) else v


def build_rows(specs: list[RunSpec], results: dict[str, dict[str, Any]],
               record: tuple[str, ...]) -> list[dict[str, Any]]:
    """A row per spec (``pending`` for a run without a result yet)."""
    rows = []
    for s in specs:
        r = results.get(s.run_id)
        row: dict[str, Any] = {"point": s.index, "run_id": s.run_id,
                               "status": r["status"] if r else "pending",
                               "error": r["error"] if r else ""}
        row.update({path: _cell(v) for path, v in s.point.items()})
        figs = r["figures"] if r else {}
        row.update({name: _cell(figs.get(name)) for name in record})
        row["wall_s"] = r["wall_s"] if r else None
        rows.append(row)
    return rows


def write_table(rows: list[dict[str, Any]], out_dir: Path) -> tuple[Path, Path]:
    """``results.parquet`` and ``results.csv`` in ``out_dir`` (each replaced atomically)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out_dir = Path(out_dir)
    pq_path, csv_path = out_dir / "results.parquet", out_dir / "results.csv"
    columns = list(rows[0]) if rows else list(FIXED)
    table = pa.Table.from_pylist(rows) if rows else pa.table({c: [] for c in columns})
    tmp = out_dir / ".results.parquet.tmp"
    pq.write_table(table, tmp)
    tmp.replace(pq_path)
    tmp = out_dir / ".results.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if v is None else v) for k, v in row.items()})
    tmp.replace(csv_path)
    return pq_path, csv_path


def read_table(path: Path) -> dict[str, list[Any]]:
    """A results table (Parquet) as ``{column: values}``."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pydict()


def comparable(columns: dict[str, list[Any]]) -> dict[str, list[Any]]:
    """The table without the columns that depend on wall time."""
    return {k: v for k, v in columns.items()
            if k not in WALL_TIME_FIGURES and k != "wall_s"}
