"""The table of mutants that no test killed, from ``mutmut results`` (after ``mutmut run``).

Grouped by function: how many survived (a test ran and passed), had no test (no selected test
calls the function), or were not checked (the run was stopped first). Written between the
``mutants`` markers of docs/mutation-report.md; the text around them is by hand: the reasons,
and what was killed since.
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from readme import script_main  # noqa: E402

LINE = re.compile(r"^\s*(?P<name>\S+?)__mutmut_(?P<number>\d+): (?P<status>.+)$")
STATUSES = ("survived", "no tests", "not checked", "timeout")


def _function(name: str) -> str:
    """mutmut's mangled name (x_f, xǁClassǁmethod) as module.Class.method."""
    module, _, function = name.rpartition(".")
    function = function.removeprefix("x_").removeprefix("x").replace("ǁ", ".").strip(".")
    return f"{module}.{function}"


def table() -> str:
    output = subprocess.run([sys.executable, "-m", "mutmut", "results"], capture_output=True,
                            text=True, check=True).stdout
    by_function: dict[str, Counter] = defaultdict(Counter)
    for line in output.splitlines():
        match = LINE.match(line)
        if match and match["status"] in STATUSES:
            by_function[_function(match["name"])][match["status"]] += 1
    totals = Counter()
    rows = ["| function | " + " | ".join(STATUSES) + " |", "|---|" + "---|" * len(STATUSES)]
    for function, counts in sorted(by_function.items(), key=lambda kv: -sum(kv[1].values())):
        totals.update(counts)
        rows.append(f"| `{function}` | " + " | ".join(str(counts[s]) for s in STATUSES) + " |")
    rows.append("| **all** | " + " | ".join(f"**{totals[s]}**" for s in STATUSES) + " |")
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(script_main(__doc__, "mutants", table))
