"""How long `import lerobot_mimicplay` and LeRobot's plugin discovery take (fresh interpreters).

Target (issue 2): `python -c "import lerobot_mimicplay"` under 2 s. Prints the median of 5 runs of
each, with a bare `python -c pass` as the baseline, all in this one run.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

CASES = {
    "python -c pass (baseline)": "pass",
    "import lerobot_mimicplay": "import lerobot_mimicplay",
    "register_third_party_plugins()": (
        "from lerobot.utils.import_utils import register_third_party_plugins; register_third_party_plugins()"
    ),
}


def time_once(code: str) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    return time.perf_counter() - start


def main(repeats: int = 5) -> None:
    for name, code in CASES.items():
        times = [time_once(code) for _ in range(repeats)]
        print(f"{name:40s} median {statistics.median(times) * 1000:8.1f} ms  (min {min(times) * 1000:.1f}, n={repeats})")


if __name__ == "__main__":
    main()
