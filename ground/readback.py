"""Read a ``.rrd`` recording back as rows, to check what a recording holds.

rerun-sdk 0.41 has no ``rr.dataframe.load_recording`` (the dataframe API moved to the catalog
server and needs ``datafusion``); its :class:`rerun.chunk.RrdReader` streams the recorded chunks
as Arrow record batches, which is all a check needs.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rerun.chunk import RrdReader

#: Columns of a chunk that are indices or control data, not components.
_NOT_COMPONENTS = {"rerun.controls.RowId", "log_time"}


@dataclass(frozen=True)
class Row:
    """One logged row: its entity, whether static, its time stamps and component values."""

    entity: str  # without the leading "/"
    static: bool
    times: dict[str, Any]  # timeline -> value (timedelta, datetime or int)
    components: dict[str, Any] = field(default_factory=dict)  # "Archetype:field" -> value


def read_rows(path: str | Path) -> list[Row]:
    """Every row of the first recording in ``path``, in the order it was logged.

    The file's chunk order depends on when the SDK's batcher flushed, which varies from run to
    run; each row's ``RowId`` is a TUID (nanoseconds, then a counter, big-endian), so sorting
    by it gives the logging order exactly.
    """
    keyed: list[tuple[bytes, int, Row]] = []
    for chunk in RrdReader(Path(path)).stream():
        batch = chunk.to_record_batch()
        timelines = [n for n in chunk.timeline_names if n != "log_time"]
        comps = [n for n in batch.schema.names if n not in _NOT_COMPONENTS and n not in timelines]
        cols = {n: batch.column(n).to_pylist() for n in (*timelines, *comps)}
        ids = (batch.column("rerun.controls.RowId").to_pylist()
               if "rerun.controls.RowId" in batch.schema.names else [b""] * batch.num_rows)
        entity = chunk.entity_path.lstrip("/")
        for i in range(batch.num_rows):
            keyed.append((ids[i], len(keyed),
                          Row(entity, chunk.is_static, {t: cols[t][i] for t in timelines},
                              {c: cols[c][i] for c in comps if cols[c][i] is not None})))
    keyed.sort(key=lambda k: (k[0], k[1]))
    return [row for _, _, row in keyed]


def by_entity(rows: list[Row]) -> dict[str, list[Row]]:
    """Rows grouped by entity path."""
    out: dict[str, list[Row]] = defaultdict(list)
    for r in rows:
        out[r.entity].append(r)
    return dict(out)


def unpack_rgba(packed: int) -> tuple[int, int, int, int]:
    """Rerun's ``0xRRGGBBAA`` colour as (r, g, b, a)."""
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255, packed & 255
