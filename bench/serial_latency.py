"""How late do valve commands reach the device?  (serial backend + pty emulator)

Usage::

    python bench/serial_latency.py [--n 50] [--period-ms 10]

Prints median / p95 / max of (emulator receive time - planned time) for both
protocols.  Informational: CI never gates on these absolute numbers.
"""
from __future__ import annotations

import argparse

from modarm.hw.emulator import measure_command_latency


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=50, help="commands per protocol")
    parser.add_argument("--period-ms", type=float, default=10.0, help="spacing of commands")
    args = parser.parse_args()
    for protocol in ("firmata", "modarm"):
        r = measure_command_latency(protocol, args.n, args.period_ms / 1000.0)
        print(f"{protocol:8s} n={r['n']}  median {r['median_ms']:.3f} ms  "
              f"p95 {r['p95_ms']:.3f} ms  max {r['max_ms']:.3f} ms")


if __name__ == "__main__":
    main()
