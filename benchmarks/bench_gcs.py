"""``piezodob sim-controller`` in real time (issue 15).  Prints one JSON object.

The server runs in its own process (as a controller would: the client's work does not
share its interpreter), at real speed with a 50 us servo time (20 kHz).  The client
(the built-in one) plays an endless wave table and records position and voltage every
20 servo cycles for ``T`` seconds while it queries ``POS?`` back to back; then:

- ``servo_rate_claimed_hz`` and ``servo_rate_achieved_hz``: the recorded points times
  the record rate over the wall-clock time between two ``DRL?`` (the stage's own clock,
  seen from outside), so 20 000 if it keeps real time;
- ``round_trip_ms_median``, ``round_trip_ms_p99``: ``POS?`` query to reply on loopback
  while the record runs (targets: under 1 ms and 5 ms);
- ``drr_points_per_s``: reading the record back with ``DRR?``.

Run: ``python benchmarks/bench_gcs.py [--quick]``.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import numpy as np

from piezodob.hw.client import SocketLink


def main() -> None:
    quick = "--quick" in sys.argv
    T = 3.0 if quick else 10.0
    proc = subprocess.Popen([sys.executable, "-m", "piezodob", "sim-controller", "--port",
                             "0"], stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline() if proc.stderr is not None else ""
        m = re.search(r"listening on ([\d.]+):(\d+)", line)
        if not m:
            raise SystemExit(f"sim-controller did not start: {line!r}")
        link = SocketLink(m.group(1), int(m.group(2)))
        link.command("WAV 1 X SIN_P 2000 100 10 2000 0 1000")
        for cmd in ("DRC 1 1 2 2 1 7", "DRT 0 0 0", "RTR 20", "WSL 1 1", "WGC 1 0",
                    "WTR 1 20 1", "WGO 1 1"):
            link.command(cmd)
        time.sleep(0.2)
        n0, t0 = int(link.query("DRL? 1").split("=")[1]), time.monotonic()
        rtt = []
        while time.monotonic() - t0 < T:
            a = time.perf_counter()
            link.query("POS? 1")
            rtt.append(time.perf_counter() - a)
        n1, t1 = int(link.query("DRL? 1").split("=")[1]), time.monotonic()
        link.command("WGO 1 0")
        a = time.perf_counter()
        _, data = link.read_record([1, 2], 1, n1)
        drr = time.perf_counter() - a
        link.close()
        r = np.array(rtt) * 1e3
        print(json.dumps({
            "servo_rate_claimed_hz": 20000.0,
            "servo_rate_achieved_hz": (n1 - n0) * 20 / (t1 - t0),
            "round_trip_ms_median": float(np.median(r)),
            "round_trip_ms_p99": float(np.percentile(r, 99)),
            "queries": int(r.size),
            "record_seconds": t1 - t0,
            "drr_points_per_s": data.shape[0] / drr,
        }, indent=2))
    finally:
        proc.terminate()
        proc.wait(timeout=10)


if __name__ == "__main__":
    main()
