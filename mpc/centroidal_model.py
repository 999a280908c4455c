"""OCS2-style centroidal model of a quadruped: the flow xdot = f(x, u) (momentum from the contact
forces and gravity, base twist from the momentum and the joint rates through the centroidal map,
ZYX Euler rates, joint rates; the equations: docs/centroidal-model.md), its exact Jacobians and
the foot kinematics. The expressions are CasADi SX built from the `pin.Model`, differentiated by
CasADi, code-generated and compiled once per model (`mpc.centroidal_codegen`, cached on disk) and
evaluated through `Function.buffer()`, which skips CasADi's Python argument conversion (the
dominant cost of a plain call).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from mpc import centroidal_codegen, centroidal_kinematics, discretization
from mpc.centroidal_indices import (
    BASE_POS,
    EULER_ZYX,
    FORCE_DIM,
    FORCES,
    JOINT_VEL,
    JOINTS,
    MOMENTUM_ANG,
    MOMENTUM_LIN,
    N_FEET,
    N_INPUT,
    N_JOINTS,
    N_STATE,
    PITCH,
)
from mpc.centroidal_kinematics import (
    CentroidalModelError,
    base_twist_from_momentum,
    build_kinematics,
    euler_zyx_rates_from_body_omega,
    foot_velocities_base,
    rotation_zyx,
)
from mpc.discretization import second_order_step
from robots.loader import Robot

__all__ = [
    "GRAVITY_WORLD_MPS2",
    "CentroidalHorizonLinearization",
    "CentroidalLinearization",
    "CentroidalModel",
    "CentroidalModelError",
]

GRAVITY_WORLD_MPS2 = np.array([0.0, 0.0, -9.81])
PITCH_LIMIT_RAD = 0.5 * np.pi - 1e-3  # the ZYX rate map is singular at +-90 deg
_FN_OPTS = {"cse": True}  # common subexpression elimination (CasADi >= 3.6)
_LIN_NAME = "centroidal_linearization"
_CHECK_NAME = "input_sum"  # last output: sum(x) + sum(u), for the NaN check
_SOURCE_FILES = (
    Path(__file__),
    Path(centroidal_kinematics.__file__),
    Path(centroidal_codegen.__file__),
    Path(discretization.__file__),
)
# Output order of the linearisation function; matrices are emitted transposed so that CasADi's
# column-major buffer is numpy's row-major (C-order) matrix, with no copy or transpose.
_LIN_OUTPUTS = (
    ("f", (N_STATE,)),
    ("f_x", (N_STATE, N_STATE)),
    ("f_u", (N_STATE, N_INPUT)),
    ("foot_pos_world_m", (N_FEET, 3)),
    ("foot_pos_x", (N_FEET, 3, N_STATE)),
    ("foot_vel_world_mps", (N_FEET, 3)),
    ("foot_vel_x", (N_FEET, 3, N_STATE)),
    ("foot_vel_u", (N_FEET, 3, N_INPUT)),
    ("com_world_m", (3,)),
    ("a_d", (N_STATE, N_STATE)),
    ("b_d", (N_STATE, N_INPUT)),
    ("c_d", (N_STATE,)),
)
_LIN_SHAPES = tuple(shape for _, shape in _LIN_OUTPUTS)


@dataclass(frozen=True)
class CentroidalLinearization:
    """The flow f (24,) at one (x, u) and its Jacobians f_x, f_u (24, 24); the feet (LF, RF, LH,
    RH) in world, (4, 3), and their Jacobian w.r.t. x (4, 3, 24; they do not depend on u); the
    feet's velocities (4, 3) and their Jacobians (4, 3, 24); the CoM (3,); the discrete model
    a_d, b_d (24, 24), c_d (24,) over the stage duration asked for (`mpc.discretization`)."""

    f: np.ndarray
    f_x: np.ndarray
    f_u: np.ndarray
    foot_pos_world_m: np.ndarray
    foot_pos_x: np.ndarray
    foot_vel_world_mps: np.ndarray
    foot_vel_x: np.ndarray
    foot_vel_u: np.ndarray
    com_world_m: np.ndarray
    a_d: np.ndarray
    b_d: np.ndarray
    c_d: np.ndarray


@dataclass(frozen=True)
class CentroidalHorizonLinearization(CentroidalLinearization):
    """`CentroidalLinearization` of N stages, stacked along a leading axis (f: (N, 24), ...)."""



def build_linearization_function(robot: Robot) -> ca.Function:
    """The uncompiled SX function (x, u, dt) -> the `_LIN_OUTPUTS` (matrices transposed) and
    sum(x) + sum(u): the flow, its Jacobians, the foot kinematics of `robot` and the discrete
    model over a stage of dt.

    Raises:
        CentroidalModelError: the robot does not have 12 joints and 4 feet, or its Pinocchio
            model is not a FreeFlyer tree of revolute joints.
    """
    if robot.n_joints != N_JOINTS or robot.n_feet != N_FEET:
        raise CentroidalModelError(
            f"the centroidal model needs {N_JOINTS} joints and {N_FEET} feet; "
            f"robot {robot.path} has {robot.n_joints} joints and {robot.n_feet} feet"
        )
    model = robot.pin_model
    x = ca.SX.sym("x", N_STATE)
    u = ca.SX.sym("u", N_INPUT)
    dt = ca.SX.sym("dt")
    q_x, qd_x = x[JOINTS], u[JOINT_VEL]
    # x and u hold joints in robot.joint_names order; Pinocchio's q / v may order them otherwise.
    q_pin = [None] * N_JOINTS
    qd_pin = [None] * N_JOINTS
    for i in range(N_JOINTS):
        q_pin[int(robot.pin_q_index[i]) - 7] = q_x[i]
        qd_pin[int(robot.pin_v_index[i]) - 6] = qd_x[i]
    kin = build_kinematics(model, robot.foot_frame_ids, ca.vertcat(*q_pin))
    rot = rotation_zyx(x[EULER_ZYX])
    joint_map_base = ca.horzcat(
        *[kin.centroidal_map_base[:, int(robot.pin_v_index[i])] for i in range(N_JOINTS)]
    )
    mass = kin.mass_kg
    momentum_base = ca.vertcat(rot.T @ x[MOMENTUM_LIN], rot.T @ x[MOMENTUM_ANG]) * mass
    v_base, omega_base = base_twist_from_momentum(kin, momentum_base, qd_x, joint_map_base)

    forces = [u[FORCES][FORCE_DIM * i : FORCE_DIM * (i + 1)] for i in range(N_FEET)]
    momentum_lin_rate = sum(forces, ca.SX.zeros(3, 1)) / mass + ca.DM(GRAVITY_WORLD_MPS2)
    torque = ca.SX.zeros(3, 1)
    for foot, force in zip(kin.feet_base_m, forces):
        torque = torque + ca.cross(rot @ (foot - kin.com_base_m), force)
    xdot = ca.vertcat(
        momentum_lin_rate,
        torque / mass,
        rot @ v_base,
        euler_zyx_rates_from_body_omega(x[EULER_ZYX], omega_base),
        qd_x,
    )
    base_pos = x[BASE_POS]
    feet_world = [rot @ foot + base_pos for foot in kin.feet_base_m]
    feet_vel_base = foot_velocities_base(kin, v_base, omega_base, ca.vertcat(*qd_pin), model)
    feet_vel = ca.vertcat(*[rot @ vel for vel in feet_vel_base])
    com_world = rot @ kin.com_base_m + base_pos

    # One Jacobian of all differentiated outputs w.r.t. (x, u) shares the forward sweeps that
    # separate jacobian() calls would repeat; CSE then halves the instruction count again.
    # NaN / inf anywhere in (x, u) makes this sum non-finite: a check inside the compiled call
    # costs ~0.2 us where numpy's isfinite on both vectors costs ~2 us.
    input_sum = ca.sum1(x) + ca.sum1(u)
    feet_world_vec = ca.vertcat(*feet_world)
    outputs = ca.vertcat(xdot, feet_world_vec, feet_vel)
    jac = ca.jacobian(outputs, ca.vertcat(x, u))
    rows_f = slice(0, N_STATE)
    rows_p = slice(N_STATE, N_STATE + 3 * N_FEET)
    rows_v = slice(N_STATE + 3 * N_FEET, N_STATE + 6 * N_FEET)
    cols_x, cols_u = slice(0, N_STATE), slice(N_STATE, N_STATE + N_INPUT)

    def dense_t(expr: ca.SX) -> ca.SX:
        return ca.densify(expr.T)

    a_d, b_d, c_d = second_order_step(xdot, jac[rows_f, cols_x], jac[rows_f, cols_u], x, u, dt)
    lin_outputs = [
        ca.densify(xdot),
        dense_t(jac[rows_f, cols_x]),
        dense_t(jac[rows_f, cols_u]),
        ca.densify(feet_world_vec),
        dense_t(jac[rows_p, cols_x]),
        ca.densify(feet_vel),
        dense_t(jac[rows_v, cols_x]),
        dense_t(jac[rows_v, cols_u]),
        ca.densify(com_world),
        dense_t(a_d),
        dense_t(b_d),
        ca.densify(c_d),
        input_sum,
    ]
    names = [name for name, _ in _LIN_OUTPUTS] + [_CHECK_NAME]
    return ca.Function(_LIN_NAME, [x, u, dt], lin_outputs, ["x", "u", "dt"], names, _FN_OPTS)


def model_fingerprint(robot: Robot) -> bytes:
    """Bytes of everything in the robot model the generated code depends on (for the cache key)."""
    model = robot.pin_model
    parts: list[np.ndarray] = [
        np.asarray(robot.pin_q_index, dtype=np.int64),
        np.asarray(robot.pin_v_index, dtype=np.int64),
        np.asarray(model.parents, dtype=np.int64),
        GRAVITY_WORLD_MPS2,
    ]
    names = [model.joints[j].shortname() for j in range(model.njoints)]
    for j in range(model.njoints):
        placement, inertia = model.jointPlacements[j], model.inertias[j]
        parts += [placement.rotation, placement.translation, np.array([inertia.mass])]
        parts += [inertia.lever, inertia.inertia]
        if model.joints[j].shortname() == "JointModelRevoluteUnaligned":
            parts.append(np.asarray(model.joints[j].extract().axis, dtype=float))
    for fid in robot.foot_frame_ids:
        frame = model.frames[fid]
        parts += [np.array([frame.parentJoint]), frame.placement.translation]
    blob = b"".join(np.ascontiguousarray(p, dtype=float).tobytes() for p in parts)
    return blob + ",".join(names).encode()


class _BufferedFunction:
    """A CasADi function with pre-bound numpy input/output buffers (see `Function.buffer`).

    All outputs of a call live in one flat array, handed out as views of it.
    """

    def __init__(
        self,
        fn: ca.Function,
        in_shapes: tuple[tuple[int, ...], ...],
        out_shapes: tuple[tuple[int, ...], ...],
    ) -> None:
        self.fn = fn
        self.inputs = [np.zeros(shape) for shape in in_shapes]
        sizes = [int(np.prod(shape)) for shape in out_shapes]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self._layout = [
            (int(a), int(b), shape) for a, b, shape in zip(offsets, offsets[1:], out_shapes)
        ]
        self.flat = np.zeros(int(offsets[-1]))
        self.outputs = self._views(self.flat)
        self._buffer, self._eval = fn.buffer()
        for i, arr in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(arr))

    def _views(self, flat: np.ndarray) -> list[np.ndarray]:
        return [flat[a:b].reshape(shape) for a, b, shape in self._layout]

    def fresh(self, *values: np.ndarray | float) -> list[np.ndarray]:
        """Evaluate into a fresh flat array and return views of it (safe to hand out): CasADi
        writes there directly, which spares copying the results (1.65 MB at N = 100); the
        buffer points at the internal arrays again before this returns."""
        flat = np.empty(self.flat.size)
        outputs = self._views(flat)
        for i, arr in enumerate(outputs):
            self._buffer.set_res(i, memoryview(arr))
        for buffer, value in zip(self.inputs, values, strict=True):
            buffer[...] = value
        try:
            self._eval()
        finally:
            for i, arr in enumerate(self.outputs):
                self._buffer.set_res(i, memoryview(arr))
        return outputs


class CentroidalModel:
    """The centroidal model of one robot, compiled once and evaluated fast; `library_path` is the
    shared object in use (None: the SX virtual machine evaluates). One instance owns pre-bound
    buffers, so it is not thread-safe; the results it hands out are copies."""

    def __init__(self, robot: Robot, cache_dir: Path | None = None, compile: bool = True) -> None:
        """Build the SX model and load (compiling on a cache miss) its shared object from
        `cache_dir` (None: `~/.cache/quadmpc/`); `compile=False` evaluates the SX function instead
        (slow, no gcc).

        Raises:
            CentroidalModelError: the robot does not fit the model, or gcc failed.
        """
        self.robot = robot
        self.mass_kg = float(robot.total_mass_kg)
        lin_fn = build_linearization_function(robot)
        self.library_path: Path | None = None
        if compile and not centroidal_codegen.compiler_available():
            warnings.warn(
                f"{centroidal_codegen.COMPILER} not found: the centroidal model runs uncompiled "
                "(about 20x slower)",
                RuntimeWarning,
                stacklevel=2,
            )
            compile = False
        if compile:
            key = centroidal_codegen.cache_key(model_fingerprint(robot), _SOURCE_FILES)
            self.library_path = centroidal_codegen.compiled_library(
                [lin_fn], "centroidal", key, cache_dir
            )
            lin_fn = ca.external(_LIN_NAME, str(self.library_path))
        self._lin_fn = lin_fn
        self._lin = _BufferedFunction(lin_fn, ((N_STATE,), (N_INPUT,), (1,)),
                                      (*_LIN_SHAPES, (1,)))
        self._horizon: dict[int, _BufferedFunction] = {}

    def evaluate(self, x: np.ndarray, u: np.ndarray, dt_s: float) -> CentroidalLinearization:
        """Flow, Jacobians and foot kinematics at (x, u), and the discrete model over a stage of
        dt_s; the arrays are fresh copies.

        Raises:
            CentroidalModelError: wrong shapes, non-finite values, |pitch| near 90 deg, or dt_s
                not a positive number.
        """
        x, u = _as_pair(x, u, (N_STATE,), (N_INPUT,))
        outs = self._lin.fresh(x, u, _stage_duration(dt_s))
        _check_values(outs[-1], x)
        return CentroidalLinearization(*outs[:-1])

    def evaluate_horizon(self, xs: np.ndarray, us: np.ndarray, dt_s: float
                         ) -> CentroidalHorizonLinearization:
        """`evaluate` at N points xs, us (N, 24), stages of dt_s, in one compiled call (CasADi
        `map`, built on first use per N, ~0.6 ms at N = 100): the arrays stacked along a leading
        stage axis.

        Raises:
            CentroidalModelError: wrong shapes, non-finite values, |pitch| near 90 deg, or dt_s
                not a positive number.
        """
        xs = np.asarray(xs, dtype=float)
        n = xs.shape[0] if xs.ndim == 2 and xs.shape[0] > 0 else -1
        xs, us = _as_pair(xs, us, (n, N_STATE), (n, N_INPUT))
        fn = self._horizon.get(n)
        if fn is None:
            # CasADi's map stacks inputs and outputs horizontally; with the (transposed,
            # column-major) layout this is exactly a C-order (N, ...) numpy array.
            fn = _BufferedFunction(
                self._lin_fn.map(n, "serial"),
                ((n, N_STATE), (n, N_INPUT), (n,)),
                (*((n, *shape) for shape in _LIN_SHAPES), (n,)),
            )
            self._horizon[n] = fn
        outs = fn.fresh(xs, us, _stage_duration(dt_s))
        _check_values(outs[-1], xs)
        return CentroidalHorizonLinearization(*outs[:-1])


def _stage_duration(dt_s: float) -> float:
    if np.ndim(dt_s) != 0 or not (math.isfinite(dt_s) and dt_s > 0.0):
        raise CentroidalModelError(f"dt_s must be a positive number; got {dt_s!r}")
    return float(dt_s)


def _as_pair(
    x: np.ndarray, u: np.ndarray, x_shape: tuple[int, ...], u_shape: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.shape != x_shape or u.shape != u_shape:
        raise CentroidalModelError(
            f"x has shape {x.shape} (expected {x_shape}), u has shape {u.shape} "
            f"(expected {u_shape}); -1 stands for any N >= 1"
        )
    return x, u


def _check_values(input_sum: np.ndarray, x: np.ndarray) -> None:
    """Raise on NaN / inf inputs (their sum is not finite) or a pitch at the Euler singularity."""
    if x.ndim == 1:
        bad_value = not math.isfinite(input_sum[0])
        bad_pitch = abs(x[PITCH]) > PITCH_LIMIT_RAD
    else:
        bad_value = not np.isfinite(input_sum).all()
        bad_pitch = bool(np.any(np.abs(x[:, PITCH]) > PITCH_LIMIT_RAD))
    if bad_value:
        raise CentroidalModelError("x or u contains NaN or inf")
    if bad_pitch:
        pitch = float(np.max(np.abs(x[..., PITCH])))
        raise CentroidalModelError(
            f"|pitch| = {pitch:.6f} rad is at the ZYX Euler singularity "
            f"(limit {PITCH_LIMIT_RAD:.6f} rad)"
        )
