"""By hand, not a test: what two live viewers cost the stack.

    python viewer_load.py BIN_DIR OUT_DIR DURATION_S SLICE_S

One real-time run of DURATION_S seconds (`BIN_DIR/supervisor run`), with two
`supervisor top` views, each in a pseudo-terminal of its own (script(1)),
attached during every other SLICE_S-second slice of the same run. Then the
sensor-to-actuator p50 and p99 with and without viewers, from the run's own
histograms/sensor_to_actuator.hlog (intervals merged per condition, the
seconds at a switch left out), and the on/off p50 ratio, as JSON; then each
second's p50 (ns). Needs the `hdrhistogram` package: run it with
target/python-venv/bin/python (tests/setup-venv target/python-venv
tests/python/requirements.txt builds it).
"""
import json
import os
import signal
import subprocess
import sys
import time

from hdrh.histogram import HdrHistogram
from hdrh.log import HistogramLogReader


def new_histogram() -> HdrHistogram:
    return HdrHistogram(1, 10_000_000_000, 3)


def start_viewers(bin_dir: str, instance: str) -> list:
    # script(1) gives each view a terminal; stdin stays open (a pipe) so
    # the view runs until it is killed.
    return [
        subprocess.Popen(
            ["script", "-qfec", f"{bin_dir}/supervisor top --instance {instance}", "/dev/null"],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        for _ in range(2)
    ]


def stop_viewers(viewers: list) -> None:
    for v in viewers:
        os.killpg(v.pid, signal.SIGKILL)
        v.wait()
    viewers.clear()


def run_with_viewers(bin_dir: str, out: str, duration: int, slice_s: int) -> set:
    """Runs the stack; returns the seconds fully inside a slice with viewers."""
    instance = f"viewerload{os.getpid()}"
    sup = subprocess.Popen(
        [f"{bin_dir}/supervisor", "run", "--out", out, "--duration", str(duration), "--instance", instance],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    for line in sup.stdout:
        if "run started" in line:
            break
    t0 = time.monotonic()
    viewers, on = [], set()
    for k in range(duration // slice_s):
        while time.monotonic() < t0 + k * slice_s:
            time.sleep(0.01)
        stop_viewers(viewers)
        if k % 2 == 1:
            viewers = start_viewers(bin_dir, instance)
            on.update(range(k * slice_s + 1, (k + 1) * slice_s))
    stop_viewers(viewers)
    sup.communicate()
    return on


def main() -> None:
    bin_dir, out, duration, slice_s = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    on = run_with_viewers(bin_dir, out, duration, slice_s)
    off = set(range(1, duration)) - on - {s for s in range(duration) if s % slice_s == 0}
    merged = {"on": new_histogram(), "off": new_histogram()}
    reader = HistogramLogReader(f"{out}/histograms/sensor_to_actuator.hlog", new_histogram())
    per_second = []
    while (h := reader.get_next_interval_histogram()) is not None:
        second = round(h.get_start_time_stamp() / 1000.0 - reader.start_time_sec)
        condition = "on" if second in on else ("off" if second in off else None)
        per_second.append((second, condition, h.get_value_at_percentile(50)))
        if condition:
            merged[condition].add(h)
    result = {
        c: {
            "count": m.get_total_count(),
            "p50_us": m.get_value_at_percentile(50) / 1000,
            "p99_us": m.get_value_at_percentile(99) / 1000,
        }
        for c, m in merged.items()
    }
    result["ratio_p50_on_off"] = result["on"]["p50_us"] / result["off"]["p50_us"]
    print(json.dumps(result, indent=1))
    print(per_second)


if __name__ == "__main__":
    main()
