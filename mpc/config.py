"""The controller's configuration, validated at construction."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mpc.centroidal_qp import CostWeights
from mpc.chip_native_qp import LINEARIZATIONS, SoftContactSettings
from mpc.exceptions import MpcError
from mpc.formulation import FORMULATIONS
from mpc.gait import Gait, trot
from mpc.swing import SwingConfig
from mpc.terrain import TerrainPerception

# The longest horizon a run builds: the QP grows linearly (48 N + 24 variables) and so does every
# tick's linearisation; the benchmarks go to N = 175 (the paper's largest).
MAX_HORIZON_STAGES = 1000


@dataclass(frozen=True)
class MpcConfig:
    """The controller's settings (N = `horizon` stages of `stage_dt_s`; ANYmal C's joint-velocity
    bound; the joint reference is the `nominal_keyframe`'s). `formulation` names one of
    `mpc.formulation.FORMULATIONS` ("hard": every constraint a row or a bound; "chip_native":
    equality rows only); `linearization`, `soft_contact` and `project_foot_velocities` (False
    keeps the joint velocities and the foot-velocity rows) apply to the chip-native one
    (docs/chip-native-formulation.md)."""

    horizon: int = 25
    stage_dt_s: float = 0.02
    friction_coefficient: float = 0.5
    max_normal_force_n: float = 600.0
    max_joint_velocity_radps: float = 7.5
    weights: CostWeights = field(default_factory=CostWeights)
    swing: SwingConfig = field(default_factory=SwingConfig)
    terrain: TerrainPerception = field(default_factory=TerrainPerception)
    gait: Gait = field(default_factory=trot)
    nominal_height_m: float = 0.5588
    nominal_keyframe: str = "standing"
    formulation: str = "hard"
    linearization: str = "shooting"
    soft_contact: SoftContactSettings = field(default_factory=SoftContactSettings)
    project_foot_velocities: bool = True

    def __post_init__(self) -> None:
        if self.formulation not in FORMULATIONS:
            raise MpcError(f"MpcConfig.formulation must be one of {tuple(FORMULATIONS)}, got "
                           f"{self.formulation!r}")
        if self.linearization not in LINEARIZATIONS:
            raise MpcError(f"MpcConfig.linearization must be one of {LINEARIZATIONS}, got "
                           f"{self.linearization!r}")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) or not (
                1 <= self.horizon <= MAX_HORIZON_STAGES):
            raise MpcError(f"MpcConfig.horizon must be an integer in [1, {MAX_HORIZON_STAGES}], "
                           f"got {self.horizon!r}")
        for name in ("stage_dt_s", "friction_coefficient", "max_normal_force_n",
                     "max_joint_velocity_radps", "nominal_height_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise MpcError(f"MpcConfig.{name} must be finite and > 0, got {value}")
