"""Export a bag to CSV: one file per topic, one row per message, flattened fields.

Columns: ``log_time_ns`` (record time), then every field path of the
message, nested with dots and indexed with brackets, e.g.
``header.stamp.sec, header.stamp.nanosec, header.frame_id, current[0],
current[1]``. Message fields keep their SI units (see the .msg files);
floats are written with ``repr`` precision, so the CSV round-trips exactly.
A topic's file is its name without the leading slash, '/' replaced by
'.', plus ``.csv`` (topic names never contain dots).
"""
from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from kickcatch_ros.bag.reader import Bag


def flatten(obj: Any, prefix: str = "", out: dict | None = None) -> dict[str, Any]:
    """A rosbags message (nested dataclasses, numpy arrays, lists) -> {path: scalar}."""
    out = {} if out is None else out
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            if f.name == "__msgtype__":   # rosbags' type tag, not a message field
                continue
            flatten(getattr(obj, f.name), f"{prefix}.{f.name}" if prefix else f.name, out)
    elif isinstance(obj, np.ndarray):
        for i, v in enumerate(obj.tolist()):
            out[f"{prefix}[{i}]"] = v
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            flatten(v, f"{prefix}[{i}]", out)
    elif isinstance(obj, (bytes, bytearray)):
        for i, v in enumerate(obj):
            out[f"{prefix}[{i}]"] = v
    elif isinstance(obj, np.generic):
        out[prefix] = obj.item()
    else:
        out[prefix] = obj
    return out


def csv_name(topic: str) -> str:
    return topic.strip("/").replace("/", ".") + ".csv"


def _cell(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v


def export_csv(bag: Bag, out_dir: str | Path, topics: Iterable[str] | None = None) -> dict:
    """Write the CSVs into ``out_dir``; return {topic: {file, rows, columns}}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list[dict]] = {}
    for msg in bag.messages(topics):
        row = {"log_time_ns": msg.log_time_ns}
        row.update(flatten(bag.decode(msg)))
        rows.setdefault(msg.topic, []).append(row)
    report = {}
    for topic, items in rows.items():
        columns = list(dict.fromkeys(k for r in items for k in r))
        path = out_dir / csv_name(topic)
        with path.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=columns, restval="")
            w.writeheader()
            for r in items:
                w.writerow({k: _cell(v) for k, v in r.items()})
        report[topic] = {"file": str(path), "rows": len(items), "columns": len(columns)}
    return report
