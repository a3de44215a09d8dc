"""Summarise a Rerun recording (.rrd) for the telemetry tests: per entity path, the number of
rows logged on the timeline and statically, and the archetype fields seen. Prints JSON.

Run with the Rerun SDK for Python of the crate's version (scripts/setup_rerun_sdk.sh)."""

import json
import sys

import pyarrow as pa
import pyarrow.compute as pc
import rerun
from rerun.experimental import RrdReader


def main(path: str) -> None:
    reader = RrdReader(path)
    out = {"rerun": rerun.__version__, "recordings": len(reader.recordings()), "entities": {}}
    for chunk in reader.stream().to_chunks():
        e = out["entities"].setdefault(
            str(chunk.entity_path), {"rows": 0, "static_rows": 0, "fields": [], "timelines": []}
        )
        if chunk.is_static:
            e["static_rows"] += chunk.num_rows
        else:
            e["rows"] += chunk.num_rows
        for t in chunk.timeline_names:
            if t not in e["timelines"]:
                e["timelines"].append(t)
        batch = chunk.to_record_batch()
        for i, field in enumerate(batch.schema):
            name = field.name
            if ":" not in name:
                continue
            if name not in e["fields"]:
                e["fields"].append(name)
            # Instances per row: how many points, scalars, ... each logged row holds.
            column = batch.column(i)
            if pa.types.is_list(column.type) or pa.types.is_large_list(column.type):
                lengths = pc.fill_null(pc.list_value_length(column), 0)
                e.setdefault("instances", {}).setdefault(name, 0)
                e["instances"][name] += pc.sum(lengths).as_py() or 0
                e.setdefault("nonempty_rows", {}).setdefault(name, 0)
                e["nonempty_rows"][name] += pc.sum(pc.greater(lengths, 0)).as_py() or 0
    json.dump(out, sys.stdout, indent=1, sort_keys=True)


if __name__ == "__main__":
    main(sys.argv[1])
