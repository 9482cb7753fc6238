"""Every benchmark of the project, one after the other (``make bench``)."""

from __future__ import annotations

import runpy
from pathlib import Path

HERE = Path(__file__).resolve().parent

for script in ("bench_core.py", "bench_nodes.py"):
    print(f"\n## {script}\n", flush=True)
    runpy.run_path(str(HERE / script), run_name="__main__")
