"""One compact summary JSON from a folder of result files (what benchmarks/results/ keeps).

Usage::

    .venv/bin/python benchmarks/bundle.py results/neural-planner-32k --json benchmarks/results/neural-planner-32k.json

The full run folders, curves and checkpoints stay under the ignored ``results/``;
the repository keeps this one file per benchmark. Every ``*.json`` in the folder becomes an
entry of ``files`` under its name. ``neural_planner.py`` results and run records are kept
whole (their curves are small); an ``iql-torch evaluate --json`` record keeps its settings,
``overall`` and environment, and its per-row ``rows`` shrink to the two columns the docs'
tables are drawn from: ``optimum`` (the exact optimal length, 3 decimals; null where no
path) and ``reached`` (a string, one ``1`` or ``0`` per row, in row order).
``neural_planner.py --plot BUNDLE.json[:GLOB]`` reads the run records of such a file.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

FORMAT = "iql_torch.bundle/1"


def compact(record: dict) -> dict:
    """The record, with an evaluation's per-row list shrunk to ``rows_optimum`` and ``rows_reached``."""
    if not isinstance(record, dict) or not isinstance(record.get("rows"), list):
        return record
    rows = record["rows"]
    out = {k: v for k, v in record.items() if k != "rows"}
    out["rows_optimum"] = [None if r.get("optimum") is None else round(float(r["optimum"]), 3) for r in rows]
    out["rows_reached"] = "".join("1" if r.get("reached") else "0" for r in rows)
    maps = sorted({str(r.get("map")) for r in rows})
    if len(maps) == 1:
        out["rows_map"] = maps[0]
    return out


def bundle(folder: Path) -> dict:
    """Every ``*.json`` of ``folder`` (sorted by name), compacted, in one dictionary."""
    files = sorted(folder.glob("*.json"))
    if not files:
        raise SystemExit(f"bundle.py: error: {folder}: no .json files there")
    out = {}
    for f in files:
        try:
            out[f.name] = compact(json.loads(f.read_text()))
        except json.JSONDecodeError as e:
            raise SystemExit(f"bundle.py: error: {f}: not JSON ({e.msg}, line {e.lineno})") from None
    return {"format": FORMAT, "source": folder.name, "files": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, help="a folder of result JSON files")
    ap.add_argument("--json", required=True, type=Path, help="the summary file to write")
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        raise SystemExit(f"bundle.py: error: {args.folder}: not a folder")
    data = bundle(args.folder)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(data, indent=None, separators=(",", ":")) + "\n")
    print(f"wrote {args.json} ({len(data['files'])} files, {args.json.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
