"""Dump the raw values of selected ULog topics with pyulog, for the Rust cross-check test.

Usage: pyulog_dump.py LOG.ulg OUT.json TOPIC:FIELD,FIELD... [TOPIC:...]
Writes {"topics": [{"topic", "instance", "timestamp": [...], "fields": {name: [...]}}]},
values in file order, NaN as null; fields the log lacks are left out.
"""
import json
import math
import sys

from pyulog import ULog


def main(argv: list[str]) -> None:
    """Parse the log once with a topic filter and write the JSON dump."""
    log_path, out_path, specs = argv[1], argv[2], argv[3:]
    wanted: dict[str, list[str]] = {}
    for spec in specs:
        topic, fields = spec.split(":", 1)
        wanted[topic] = [f for f in fields.split(",") if f]
    ulog = ULog(log_path, list(wanted.keys()))
    out = []
    for d in ulog.data_list:
        if d.name not in wanted:
            continue
        fields = {}
        for f in wanted[d.name]:
            if f in d.data:
                fields[f] = [None if (isinstance(v, float) and math.isnan(v)) else v for v in d.data[f].tolist()]
        out.append({
            "topic": d.name,
            "instance": int(d.multi_id),
            "timestamp": [int(t) for t in d.data["timestamp"].tolist()],
            "fields": fields,
        })
    with open(out_path, "w") as fh:
        json.dump({"topics": out}, fh)


if __name__ == "__main__":
    main(sys.argv)
