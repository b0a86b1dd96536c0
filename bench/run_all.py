"""Run every benchmark in turn (``make bench``); each writes its own page under docs/."""

from __future__ import annotations

import importlib
import sys
import time

BENCHMARKS = ("bench.foundation", "bench.sonar", "bench.camera", "bench.fusion", "bench.planner",
              "bench.fidelity", "bench.cpu", "bench.replay", "bench.scenarios", "bench.faults")


def main() -> int:
    failed = []
    for name in BENCHMARKS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError:
            print(f"== {name}: not present, skipped")
            continue
        print(f"== {name}", flush=True)
        start = time.monotonic()
        try:
            code = module.main()
        except SystemExit as exc:
            code = exc.code
        if code not in (0, None):
            failed.append(name)
        print(f"== {name}: {time.monotonic() - start:.0f} s", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
