"""Runs that survive: flat memory over run length, every exit path saved, outputs never corrupt.

Each run here is a subprocess of the real command line (or of `run_walk`), so resident memory and
signals are those of a user's run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
QUADMPC = [sys.executable, "-m", "experiments"]
ENV = {**os.environ, "MUJOCO_GL": "egl"}

_PEAK_RSS_SCRIPT = """
import resource, sys
from pathlib import Path
from experiments.runs.walk import WalkConfig, run_walk
from sim.closed_loop import LoopConfig
run_walk(WalkConfig(loop=LoopConfig(duration_s=float(sys.argv[1])), output_dir=Path(sys.argv[2]),
                    progress=False))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux
"""


def _peak_rss_mib(duration_s: float, out: Path) -> float:
    done = subprocess.run([sys.executable, "-c", _PEAK_RSS_SCRIPT, str(duration_s), str(out)],
                          capture_output=True, text=True, cwd=REPO, env=ENV, check=True)
    return int(done.stdout.split()[-1]) / 1024.0


def test_peak_memory_does_not_grow_with_run_length(tmp_path):
    """A 6 s walk (300 ticks) with recording peaks no higher than a 2 s one (100 ticks), within
    noise: keeping each tick's QP and plan (about 0.8 MB a tick at N = 25) would add some 150 MB."""
    short = _peak_rss_mib(2.0, tmp_path / "short")
    long = _peak_rss_mib(6.0, tmp_path / "long")
    assert long - short < 25.0, (short, long)
    assert json.loads((tmp_path / "long" / "summary.json").read_text())["ticks"] == 300
