#!/usr/bin/env python3
"""Reads topics of a running stack with iceoryx2's Python bindings and
crates/hand-bus/python/hand_bus.py, for tests/python.rs.

    read_topics.py --instance NAME --out FILE [--topics plant/state,...]

Waits (up to --wait-s) for the stack's services, then drains every topic
until none has brought a sample for --quiet-s. Writes one JSON object per
sample: {"topic": "plant/state", "sample": {field: value}}, every float as
its repr (a string, so that NaN and every bit survive), every integer as is.
Exit 0 when something was read, 1 when the stack never appeared.
"""

import argparse
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "crates/hand-bus/python"))

import iceoryx2 as iox2  # noqa: E402

import hand_bus  # noqa: E402


def exact(value):
    """Floats as repr strings (nested dicts and lists too)."""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, dict):
        return {k: exact(v) for k, v in value.items()}
    if isinstance(value, list):
        return [exact(v) for v in value]
    return value


def open_all(node, instance, topics, wait_s):
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return {name: hand_bus.subscribe(node, instance, hand_bus.TOPICS[name]) for name in topics}
        except hand_bus.StackNotRunning:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def stale_layout_message(node, instance) -> str:
    """What a reader built from the previous layout is told."""

    class OldPlantState(hand_bus.PlantState):
        type_name = staticmethod(lambda: f"hand_bus::PlantState@v{hand_bus.LAYOUT_VERSION - 1}")

    old = hand_bus.Topic("plant", "state", OldPlantState)
    try:
        hand_bus.subscribe(node, instance, old)
    except RuntimeError as e:
        return str(e)
    return "opened"


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--instance", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--topics", default="plant/state,plant/record,vision/estimate,supervisor/aggregates")
    parser.add_argument("--wait-s", type=float, default=60.0)
    parser.add_argument("--quiet-s", type=float, default=1.0)
    args = parser.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    try:
        subscribers = open_all(node, args.instance, args.topics.split(","), args.wait_s)
    except hand_bus.StackNotRunning as e:
        print(e, file=sys.stderr)
        return 1
    print("subscribed", flush=True)
    print(f"stale layout: {stale_layout_message(node, args.instance)}", flush=True)

    read = 0
    last_sample = time.monotonic()
    with open(args.out, "w") as out:
        while time.monotonic() - last_sample < args.quiet_s:
            for name, subscriber in subscribers.items():
                for sample in hand_bus.samples(subscriber):
                    out.write(json.dumps({"topic": name, "sample": exact(sample.to_dict())}) + "\n")
                    read += 1
                    last_sample = time.monotonic()
            time.sleep(0.002)
    print(f"read {read} samples", flush=True)
    return 0 if read else 1


if __name__ == "__main__":
    sys.exit(main())
