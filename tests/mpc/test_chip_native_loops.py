"""The chip-native QP's compiled fill against the QP written out densely, stage by stage, from
its formulas (the module docstring of mpc.chip_native_qp): the same matrices and vectors; with
the dense reference in NumPy's own products (matmul per stage, einsum) the same bit for bit,
which is what keeps the closed loop identical to the NumPy build it replaced. A value off the
fixed pattern is named."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mpc import centroidal_indices as ix
from mpc.chip_native_loops import einsum_matvec
from mpc.chip_native_qp import ChipNativeQpBuilder
from mpc.controller import MpcConfig, MpcController
from mpc.exceptions import MpcError
from mpc.reference import CommandProfile, VelocityCommand
from mpc.relaxed_barrier import expand_force_barriers
from mpc.stage_layout import StageLayout
from qp.osqp.adapter import OsqpSettings
from qp.registry import make_solver

HORIZON = 6
NX, NF = ix.N_STATE, 12


@pytest.fixture(scope="module")
def walk(centroidal_robot, centroidal_model):
    """A controller and its plans over 0.6 s of chip-native trot (swings from 0.3 s)."""
    from mpc.centroidal_state import state_from_mujoco
    from sim.closed_loop import ClosedLoop, LoopConfig

    controller = MpcController(centroidal_robot, centroidal_model,
                               MpcConfig(horizon=HORIZON, formulation="chip_native"),
                               make_solver("osqp", settings=OsqpSettings(max_iter=200)))
    plans = []

    class Keep:
        def on_tick(self, loop, record):
            plans.append(record.plan)

        def on_end(self, loop, outcome):
            pass

    loop = ClosedLoop(centroidal_robot, controller, state_from_mujoco, LoopConfig(duration_s=0.6),
                      CommandProfile.constant(VelocityCommand(0.5)), (Keep(),))
    loop.reset()
    assert not loop.run().fell
    return controller, plans


def _mixed_plan(plans):
    return next(p for p in plans[10:] if not p.contact.all())


def _dense(builder: ChipNativeQpBuilder, x_measured, lin, contact, x_ref, u_ref):
    """(P, q, A, b, constant) of the chip-native QP, dense, stage by stage in NumPy."""
    lay, n, w, dt = builder.layout, builder.layout.horizon, builder.weights, builder.stage_dt_s
    nv, nu = lay.n_variables, lay.n_input
    rows = builder.keeps_foot_rows
    S = np.repeat(contact, 3, axis=1).astype(float)
    E = np.zeros_like(lin.E) if rows else lin.E
    q_state, r_qd = 2 * dt * w.state_diagonal(), 2 * dt * builder.joint_velocity_weight
    r_f, q_terminal = 2 * dt * w.contact_force, 2 * w.terminal_factor * w.state_diagonal()
    A = np.zeros((lay.n_eq, nv))
    b = np.zeros(lay.n_eq)
    P = np.zeros((nv, nv))
    q = np.zeros(nv)
    A[:NX, :NX] = np.eye(NX)
    b[:NX] = x_measured - lin.x_bar[0]
    f_bar = lin.u_bar[:, ix.FORCES] * S
    barrier = expand_force_barriers(f_bar.reshape(n, 4, 3), contact, builder.friction_coefficient,
                                    builder.soft.cone_regularization_n2, builder.soft.barrier,
                                    builder.soft.weight * dt)
    qd_err = lin.u_bar[:, ix.JOINT_VEL] - u_ref[:, ix.JOINT_VEL]
    x_err = lin.x_bar - x_ref
    f_err = f_bar - u_ref[:, ix.FORCES] * S
    for k in range(n):
        xs, us, xn = slice(lay.x_start(k), lay.x_start(k) + NX), lay.u_start(k), lay.x_start(k + 1)
        r = slice(NX * (k + 1), NX * (k + 2))
        B_qd = lin.B[k][:, ix.JOINT_VEL]
        A[r, xs] = -(lin.A[k] + B_qd @ E[k])
        A[r, us:us + NF] = -(lin.B[k][:, ix.FORCES] * S[k])
        A[r, xn:xn + NX] = np.eye(NX)
        pred = (np.einsum("ij,j->i", lin.A[k], lin.x_bar[k])
                + np.einsum("ij,j->i", lin.B[k], lin.u_bar[k]) + lin.c[k])
        b[r] = pred - lin.x_bar[k + 1]
        etr = np.einsum("ji,jl->il", E[k], r_qd)
        P[xs, xs] = etr @ E[k] + np.diag(q_state)
        for foot in range(4):
            f = slice(us + 3 * foot, us + 3 * foot + 3)
            P[f, f] = barrier.hess[k, foot]
        P[us:us + NF, us:us + NF] += r_f * np.eye(NF)
        q[xs] = q_state * x_err[k] + np.einsum("ij,j->i", etr, qd_err[k])
        q[us:us + NF] = r_f * f_err[k] + barrier.grad[k].ravel()
        if rows:
            A[r, us + NF:us + nu] = -B_qd
            fr = slice(NX * (n + 1) + NF * k, NX * (n + 1) + NF * (k + 1))
            A[fr, xs] = lin.foot_vel_x[k]
            A[fr, us + NF:us + nu] = lin.foot_vel_qd[k]
            dqd = lin.u_bar[k, ix.JOINT_VEL] - lin.u_lin[k, ix.JOINT_VEL]
            b[fr] = lin.foot_vel_ref[k] - lin.foot_vel[k] - lin.foot_vel_qd[k] @ dqd
            P[us + NF:us + nu, us + NF:us + nu] = r_qd
            q[us + NF:us + nu] = qd_err[k] @ r_qd
    xs = slice(lay.x_start(n), lay.x_start(n) + NX)
    P[xs, xs] = np.diag(q_terminal)
    q[xs] = q_terminal * x_err[n]
    constant = 0.5 * (np.sum(q_state * x_err[:-1] ** 2) + np.sum(r_f * f_err**2)
                      + np.einsum("ki,ij,kj->", qd_err, r_qd, qd_err)
                      + np.sum(q_terminal * x_err[-1] ** 2))
    return P, q, A, b, constant


def _rows_builder(controller) -> ChipNativeQpBuilder:
    b = controller.formulation.builder
    return ChipNativeQpBuilder(layout=StageLayout.chip_native_with_foot_rows(HORIZON),
                               patterns=controller._sample_patterns(), weights=b.weights,
                               stage_dt_s=b.stage_dt_s, friction_coefficient=b.friction_coefficient,
                               max_normal_force_n=b.max_normal_force_n,
                               joint_velocity_weight=b.joint_velocity_weight, soft=b.soft)


def _x_measured(plan):
    return plan.linearization.x_bar[0] + 1e-3 * np.arange(NX)


@pytest.mark.parametrize("foot_rows", [False, True])
def test_fill_is_the_dense_qp(walk, foot_rows):
    controller, plans = walk
    builder = _rows_builder(controller) if foot_rows else controller.formulation.builder
    for plan in (plans[3], _mixed_plan(plans)):
        args = (_x_measured(plan), plan.linearization, plan.contact, plan.x_ref, plan.u_ref)
        qp = builder.build(*args)
        P, q, A, b, constant = _dense(builder, *args)
        for got, want in ((qp.P.toarray(), P), (qp.A.toarray(), A), (qp.q, q), (qp.b, b)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-14 * np.abs(want).max())
        assert qp.metadata["objective_constant"] == pytest.approx(constant, rel=1e-14)
        # the stored pattern is the fixed one: no explicit zeros dropped or added
        assert qp.A.nnz == builder._A_pattern.nnz and qp.P.nnz == builder._P_pattern.nnz


def test_fill_is_numpys_build_bit_for_bit(walk):
    """The fill sums in the order of NumPy's matmul (BLAS per stage) and einsum, so the closed
    loop is the NumPy build's bit for bit; if an upgraded NumPy (another SIMD baseline for
    einsum) or OpenBLAS breaks this, the walks change in their last bits, not in substance."""
    controller, plans = walk
    builder = controller.formulation.builder
    plan = _mixed_plan(plans)
    args = (_x_measured(plan), plan.linearization, plan.contact, plan.x_ref, plan.u_ref)
    qp = builder.build(*args)
    P, q, A, b, constant = _dense(builder, *args)
    np.testing.assert_array_equal(qp.P.toarray(), P)
    np.testing.assert_array_equal(qp.A.toarray(), A)
    np.testing.assert_array_equal(qp.q, q)
    np.testing.assert_array_equal(qp.b, b)
    # the constant (a reported number, not a QP entry) is summed stage by stage in the fill
    assert qp.metadata["objective_constant"] == pytest.approx(constant, rel=1e-14)


@pytest.mark.parametrize("length", [1, 2, 3, 7, 8, 9, 12, 16, 24, 25, 31])
def test_einsum_matvec_sums_in_einsums_order(rng, length):
    M = rng.standard_normal((5, length)) * 10.0 ** rng.integers(-8, 8, (5, length))
    v = rng.standard_normal(length)
    out = np.empty(5)
    einsum_matvec(M, v, np.empty((2, 5)), out)
    np.testing.assert_allclose(out, M @ v, rtol=1e-9, atol=1e-9 * np.abs(M).max())
    np.testing.assert_array_equal(out, np.einsum("ij,j->i", M, v))


def _perturbed(lin, **changes):
    from dataclasses import replace

    return replace(lin, **{name: value for name, value in changes.items()})


@pytest.mark.parametrize("block", ["projection E", "projected dynamics A + B_qd E",
                                   "dynamics B (forces)"])
def test_a_value_off_the_pattern_is_named(walk, block):
    controller, plans = walk
    builder = controller.formulation.builder
    plan = _mixed_plan(plans)
    lin = plan.linearization
    k = 2
    if block == "projection E":
        E = lin.E.copy()
        E[k, 5, ix.BASE_POS.start] = 3e-4  # no foot velocity depends on the base position
        bad = _perturbed(lin, E=E)
    elif block == "projected dynamics A + B_qd E":
        A = lin.A.copy()
        A[k, 0, NX - 1] = 3e-4  # the linear momentum's rate does not depend on a joint angle
        bad = _perturbed(lin, A=A)
    else:
        B = lin.B.copy()
        k, foot = next((s, f) for s in range(HORIZON) for f in range(4) if plan.contact[s, f])
        B[k, NX - 1, 3 * foot] = 3e-4  # a force moves no joint
        bad = _perturbed(lin, B=B)
    with pytest.raises(MpcError, match=re.escape(f"{block} has a non-zero of size 0.0003 outside")):
        builder.build(_x_measured(plan), bad, plan.contact, plan.x_ref, plan.u_ref)
