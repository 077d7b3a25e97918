"""How close to their planned time do valve commands leave, and reach the device?

    .venv/bin/python bench/serial_latency.py [--steps 60] [--period-ms 50] [--protocol NAME ...]

The real path: ``modarm run --backend serial --realtime`` (sequencer + SerialBackend
over pyserial) against ``modarm emulate`` running in its *own process* behind a
pseudo-terminal, so the device's clock is not stalled by the host's interpreter.

* departure = time the command's bytes were written (the run log's ``io`` tx entry,
  run time) − the step's planned time;
* arrival = emulator receive time − planned time, both relative to the first step
  (CLOCK_MONOTONIC is shared by both processes, the offset between run time and it is
  not, so arrival is reported relative to the first command).

Baseline in the same run: the same schedule driven by a bare ``time.sleep`` loop
(no busy-wait), what a naive sequencer would do.  Informational: never gates CI.

Protocols: every installed one whose link offers an emulated device (firmata and
modarm, plus any plugin's), or those given with ``--protocol``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _stats(values_ms: list[float]) -> str:
    v = sorted(values_ms)
    n = len(v)
    return (f"median {v[n // 2]:6.3f}  p95 {v[min(n - 1, int(0.95 * n))]:6.3f}  "
            f"max {v[-1]:6.3f} ms  (n={n})")


def _sequence(folder: Path, steps: int, period_s: float) -> Path:
    lines = [f"arm: {ROOT / 'arms' / 'cap_opener.yaml'}", "steps:"]
    for k in range(steps):
        state = "on" if k % 2 == 0 else "off"
        lines.append(f"  - {{name: s{k}, duration_s: {period_s}, valves: {{V1: {state}}}}}")
    path = folder / "latency.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _emulator(protocol: str, record: Path) -> tuple[subprocess.Popen, str]:
    # `modarm emulate` in a process of its own, started through the CLI's main() so
    # that neither the console script nor `python -m` has to be on hand.
    code = "import sys; from modarm.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, "emulate", "--protocol", protocol,
                             "--record", str(record)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    return proc, proc.stdout.readline().strip()


def measure(protocol: str, steps: int, period_s: float) -> dict:
    from modarm.api import load_sequence, run_sequence
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        seq = load_sequence(_sequence(folder, steps, period_s))
        record = folder / "device.json"
        proc, port = _emulator(protocol, record)
        try:
            log = run_sequence(seq, backend="serial", mode="realtime", port=port, protocol=protocol,
                               json_path=str(folder / "run.json"))
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=10)
        run = json.loads((folder / "run.json").read_text())
        device = json.loads(record.read_text())
    planned = [s["planned_s"] for s in run["steps"] if s["name"].startswith("s")]
    txs = [e for e in run["io"] if e["dir"] == "tx"]
    departure = []
    for t_plan in planned:
        first = next(e for e in txs if e["t_s"] >= t_plan - 1e-6)
        departure.append(1000 * (first["t_s"] - t_plan))
    # the device's view: level changes of the V1 pin/channel, in order
    changes, level = [], 0          # vented at open: the first step switches V1 on
    for e in device["events"]:
        lv = e["outputs"].get("2")
        if lv is not None and lv != level and e["command"] not in ("WATCHDOG_VENT", "DISCONNECT"):
            changes.append(e["t"])
            level = lv
    changes = changes[:len(planned)]
    arrival = [1000 * ((c - changes[0]) - (p - planned[0])) for c, p in zip(changes, planned)]
    return {"departure": departure, "arrival": arrival[1:], "jitter": run.get("jitter"),
            "log": log}


def naive_baseline(steps: int, period_s: float) -> list[float]:
    """A plain sleep loop on the same schedule: how late it wakes (ms)."""
    start = time.perf_counter() + 0.01
    late = []
    for k in range(steps):
        due = start + k * period_s
        time.sleep(max(0.0, due - time.perf_counter()))
        late.append(1000 * (time.perf_counter() - due))
    return late


def emulated_protocols() -> list[str]:
    """Installed protocols that ``modarm emulate`` can serve."""
    from modarm import plugins
    from modarm.hw.link import Link
    return [name for name in plugins.names(plugins.LINKS)
            if plugins.load(plugins.LINKS, name, Link).device is not None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--period-ms", type=float, default=50.0)
    parser.add_argument("--protocol", action="append", metavar="NAME",
                        help="measure this protocol (repeatable; default: every emulated one)")
    args = parser.parse_args()
    os.environ.setdefault("CI", "1")
    period = args.period_ms / 1000
    print(f"{args.steps} valve steps every {args.period_ms:g} ms, emulator in its own process")
    base = naive_baseline(args.steps, period)
    print(f"  baseline time.sleep loop wake-up      {_stats(base)}")
    for protocol in args.protocol or emulated_protocols():
        r = measure(protocol, args.steps, period)
        print(f"  {protocol:<8} departure (host wrote)     {_stats(r['departure'])}")
        print(f"  {protocol:<8} arrival (device, rel.)     {_stats([abs(a) for a in r['arrival']])}")
    print("target: departure within 2 ms of plan")


if __name__ == "__main__":
    main()
