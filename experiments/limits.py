"""The bound of every size-like input and the memory a run's sizes ask for, checked before
anything is built (README, "Bounds"). The bounds live where the value is used (each config's
`__post_init__` applies its own); this module gathers them for the command line and the docs and
adds the one check no config can make alone: whether the sizes fit in this machine's memory.
"""

from __future__ import annotations

from typing import Any

from experiments.exceptions import ConfigError

# The bounds with no config of their own to live in (this module stays light: the command line
# imports it while it builds its parser).
MAX_REFINE_PASSES = 100  # solve --refine: each pass is one more emulator run; 3 reach float64 noise
MAX_OSQP_ITERATIONS = 10**7  # --osqp-max-iter (OSQP's own counter is a C integer)
# Mirrors of mpc.config.MAX_HORIZON_STAGES and neuro_solver.settings.MAX_ITERATIONS and
# MAX_WEIGHT_DEADBAND_LSB for the parser (importing the model would slow every command's start);
# tests/test_hostile_inputs.py keeps them equal, and the configs check their own again.
MAX_HORIZON_STAGES = 1000
MAX_PIPG_ITERATIONS = 10**7
MAX_WEIGHT_DEADBAND_LSB = 252
# What one MPC stage holds at run time: an upper estimate with margin, not a measurement (the QP's
# blocks, about 2000 stored entries a stage, in P, A, the builder's copies and a solver's
# factorisation or network, the plan and the linearisation); the bench soak's 245 MiB at N = 25 is
# under BASE_RUN_BYTES + 25 stages.
HORIZON_BYTES_PER_STAGE = 4 * 2**20
BASE_RUN_BYTES = 400 * 2**20  # a walk's Python, MuJoCo, Pinocchio and compiled model



def bounds() -> dict[str, tuple[str, int | float]]:
    """Every size-like input's bound, by option: (what it counts, the largest value)."""
    from mpc.config import MAX_HORIZON_STAGES
    from neuro_solver.settings import MAX_ITERATIONS
    from sim.closed_loop import MAX_INITIAL_JOINT_NOISE_RAD
    from sim.terrain import MAX_TERRAIN_CELLS

    return {"--horizon": ("MPC stages", MAX_HORIZON_STAGES),
            "--iterations": ("PIPG iterations per solve", MAX_ITERATIONS),
            "--refine": ("refinement passes (solve)", MAX_REFINE_PASSES),
            "--osqp-max-iter": ("OSQP iterations", MAX_OSQP_ITERATIONS),
            "terrain": ("rough height-field cells", MAX_TERRAIN_CELLS),
            "--initial-joint-noise": ("joint perturbation std [rad]", MAX_INITIAL_JOINT_NOISE_RAD)}


def available_memory_bytes() -> int | None:
    """MemAvailable from /proc/meminfo (None where it cannot be read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _check_fits(what: str, need: float, option: str) -> None:
    available = available_memory_bytes()
    if available is not None and need > available:
        raise ConfigError(f"{option}: {what} needs about {need / 2**30:.3g} GiB, more than the "
                          f"{available / 2**30:.3g} GiB of memory available")


def horizon_memory_bytes(horizon: int) -> float:
    """The estimated peak memory of a closed-loop run at horizon N."""
    return BASE_RUN_BYTES + HORIZON_BYTES_PER_STAGE * float(horizon)


def terrain_memory_bytes(terrain: Any) -> float:
    """The memory a terrain's generation holds (0 for the box terrains)."""
    from sim.terrain import ROUGH_BYTES_PER_CELL

    cells = getattr(terrain, "grid_cells", 0.0)
    return float(cells) * ROUGH_BYTES_PER_CELL


def check_run_memory(horizon: int, terrain: Any = None, option: str = "--horizon") -> None:
    """Refuse a run whose horizon and terrain do not fit in the memory available now.

    Raises:
        ConfigError: naming `option`, the estimate and what is available.
    """
    _check_fits(f"a run at N = {horizon}", horizon_memory_bytes(horizon) + terrain_memory_bytes(terrain),
                option)


def check_terrain_memory(terrain: Any, option: str = "terrain") -> None:
    """Refuse a terrain whose generation does not fit in the memory available now."""
    if terrain is not None:
        _check_fits(f"the {terrain.kind} terrain", terrain_memory_bytes(terrain), option)
