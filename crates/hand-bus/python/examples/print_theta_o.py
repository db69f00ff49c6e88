#!/usr/bin/env python3
"""Prints the object's orientation θo of a running stack, live.

    python crates/hand-bus/python/examples/print_theta_o.py [--instance hand] [--rate 10]

Needs iceoryx2's Python bindings (pip install iceoryx2==0.10.0) and a
running stack (`supervisor run --out DIR`). Polls the plant's state topic
at --rate Hz and prints the newest state each time; exits when the stack
stops publishing for 2 s or on Ctrl-C.
"""

import argparse
import math
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import iceoryx2 as iox2  # noqa: E402

import hand_bus  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instance", default="hand", help="the stack's instance (default: hand)")
    parser.add_argument("--rate", type=float, default=10.0, help="lines per second (default: 10)")
    args = parser.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    try:
        states = hand_bus.subscribe(node, args.instance, hand_bus.PLANT_STATE)
    except hand_bus.StackNotRunning as e:
        print(e, file=sys.stderr)
        return 1

    last_heard = time.monotonic()
    try:
        while time.monotonic() - last_heard < 2.0:
            newest = None
            for newest in hand_bus.samples(states):
                pass
            if newest is not None:
                last_heard = time.monotonic()
                print(
                    f"seq {newest.seq:>7}  θo {math.degrees(newest.theta_o):8.3f}°  "
                    f"θ11 {math.degrees(newest.theta11):8.3f}°  θ21 {math.degrees(newest.theta21):8.3f}°",
                    flush=True,
                )
            time.sleep(1.0 / args.rate)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
