"""Reads every histograms/NAME.hlog of a run with Python's hdrhistogram
package (HistogramLogReader), an implementation independent of the Rust
writer, and prints, as JSON, each log's intervals: start (s since the
run's start), length (s), count and max (ns).

    python read_hlog.py RUN_DIR
"""

import json
import pathlib
import sys

from hdrh.histogram import HdrHistogram
from hdrh.log import HistogramLogReader


def intervals(path: pathlib.Path) -> list:
    # The reference histogram only gives the reader its shape; every
    # interval is decoded with the shape its own header records.
    reference = HdrHistogram(1, 10_000_000_000, 3)
    reader = HistogramLogReader(str(path), reference)
    out = []
    while True:
        h = reader.get_next_interval_histogram()
        if h is None:
            break
        out.append(
            {
                "start_s": h.get_start_time_stamp() / 1000.0 - reader.start_time_sec,
                "length_s": (h.get_end_time_stamp() - h.get_start_time_stamp()) / 1000.0,
                "count": h.get_total_count(),
                "max_ns": h.get_max_value(),
            }
        )
    reader.close()
    return out


def main() -> None:
    run = pathlib.Path(sys.argv[1])
    logs = sorted((run / "histograms").glob("*.hlog"))
    print(json.dumps({p.stem: intervals(p) for p in logs}))


if __name__ == "__main__":
    main()
