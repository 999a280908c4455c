"""The two reductions the lab's scores share: a closed-loop run's speed error over OSQP's on the
same run (a fall: infinite, so it ranks last), and the geometric mean over windows or scenarios."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def speed_error_ratio(run: dict[str, Any], osqp: dict[str, Any]) -> float:
    """The run's mean speed error over OSQP's (inf when it fell)."""
    if run["fell"]:
        return math.inf
    return run["mean_speed_error_mps"] / max(osqp["mean_speed_error_mps"], 1e-9)


def geometric_mean(values: Any) -> float:
    """exp(mean(log v)), each v floored at 1e-12; inf when any value is."""
    return float(math.exp(np.mean(np.log(np.maximum(np.asarray(values, dtype=float), 1e-12)))))
