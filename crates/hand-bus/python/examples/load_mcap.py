#!/usr/bin/env python3
"""Loads a run's recording (DIR/run.mcap) into numpy arrays.

    python crates/hand-bus/python/examples/load_mcap.py DIR/run.mcap [--topic /plant/state]

As a module: `load(path, topic)` returns the channel's messages as columns,
{field: numpy array}, in the recorded order. Nested fields are joined with
dots (`/plant/record` has `state.theta_o`, `command.u11`), arrays are
indexed (`d_n[0]`). Every message of the recording is JSON (the sample's
fields plus `publish_time_ns` and `sequence`); NaN and infinities are
written as strings ("NaN", "inf", "-inf", "NaN:0x<bits>") and come back as
floats here. Needs `pip install mcap numpy` (and zstandard for the
compressed chunks).

Without --topic, prints each channel's message count, then θo's range and
final value from /plant/state.
"""

import argparse
import json
import math
import struct
import sys
from collections import defaultdict

import numpy as np
from mcap.reader import make_reader


def _number(value):
    """A JSON value of a float field back to a float (NaN and inf included)."""
    if isinstance(value, str):
        if value == "NaN":
            return math.nan
        if value in ("inf", "-inf"):
            return float(value)
        if value.startswith("NaN:0x"):
            return struct.unpack("<d", struct.pack("<Q", int(value[6:], 16)))[0]
        raise ValueError(f"not a recorded number: {value!r}")
    return value


def _flatten(prefix, value, out):
    if isinstance(value, dict):
        for key, v in value.items():
            _flatten(f"{prefix}.{key}" if prefix else key, v, out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _flatten(f"{prefix}[{i}]", v, out)
    else:
        out[prefix] = _number(value)


def channels(path):
    """{topic: message count} of the recording."""
    counts = defaultdict(int)
    with open(path, "rb") as f:
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] += 1
    return dict(counts)


def load(path, topic):
    """The messages of channel `topic` as {field: numpy array}, in order.
    Integers stay exact (uint64 where they do not fit int64's range)."""
    rows = []
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[topic]):
            flat = {}
            _flatten("", json.loads(message.data), flat)
            rows.append(flat)
    if not rows:
        raise KeyError(f"{path} has no message on {topic}: see channels({path!r})")
    columns = {}
    for key in rows[0]:
        values = [r[key] for r in rows]
        if all(isinstance(v, int) for v in values):
            columns[key] = np.array(values, dtype=np.uint64 if max(values) > 2**63 - 1 else np.int64)
        else:
            columns[key] = np.array(values, dtype=np.float64)
    return columns


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mcap", help="the run's run.mcap")
    parser.add_argument("--topic", help="print this channel's columns as JSON lists")
    args = parser.parse_args()
    if args.topic:
        columns = load(args.mcap, args.topic)
        print(json.dumps({k: [repr(x) if isinstance(x, float) else x for x in v.tolist()] for k, v in columns.items()}))
        return 0
    for topic, count in sorted(channels(args.mcap).items()):
        print(f"{topic:28} {count:>8} messages")
    state = load(args.mcap, "/plant/state")
    theta = np.degrees(state["theta_o"])
    print(f"θo from {theta.min():.3f}° to {theta.max():.3f}°, last {theta[-1]:.3f}° at sample {state['seq'][-1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
