"""The chip-native formulation: its QPs are in Loihi 2's class (equality rows only, a fixed
pattern), its optimum mapped back to full inputs meets the projected foot-velocity constraints and
the discrete dynamics, and it equals the optimum of the same problem written another way: the
unprojected QP (foot-velocity equalities and zero swing forces as rows, absolute coordinates)
with the same penalty terms, built densely here and solved by Clarabel directly."""

from __future__ import annotations

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from mpc import centroidal_indices as ix
from mpc.controller import MpcConfig, MpcController
from mpc.reference import CommandProfile, VelocityCommand
from mpc.relaxed_barrier import expand_force_barriers
from qp.clarabel_adapter import ClarabelSettings
from qp.osqp.adapter import OsqpSettings
from qp.registry import make_solver, solve_once

HORIZON = 8
DT_S = MpcConfig().stage_dt_s
TIGHT = ClarabelSettings(1e-10, 1e-10, 1e-10)


@pytest.fixture(scope="module")
def ticks(centroidal_robot, centroidal_model):
    """Plans of 0.8 s of chip-native trot under OSQP (the trot's first swings start at 0.3 s)."""
    from mpc.centroidal_state import state_from_mujoco
    from sim.closed_loop import ClosedLoop, LoopConfig

    config = MpcConfig(horizon=HORIZON, formulation="chip_native")
    controller = MpcController(centroidal_robot, centroidal_model, config,
                               make_solver("osqp", settings=OsqpSettings(max_iter=200)))
    plans = []

    class Keep:
        def on_tick(self, loop, record):
            plans.append((record.plan, state_from_mujoco(centroidal_robot, loop.qpos.copy(),
                                                         loop.qvel.copy())))

        def on_end(self, loop, outcome):
            pass

    loop = ClosedLoop(centroidal_robot, controller, state_from_mujoco, LoopConfig(duration_s=0.8),
                      CommandProfile.constant(VelocityCommand(0.5)), (Keep(),))
    loop.reset()
    assert not loop.run().fell
    return controller, [p for p, _ in plans]


def test_every_qp_is_in_the_chips_class_with_one_pattern(ticks):
    _, plans = ticks
    first = plans[0].qp
    for plan in plans:
        qp = plan.qp
        assert qp.n_ineq == 0 and not np.any(np.isfinite(qp.lb)) and not np.any(np.isfinite(qp.ub))
        assert qp.n_eq == 24 * (HORIZON + 1) and qp.n_variables == 36 * HORIZON + 24
        for name in ("A", "P"):
            a, b = getattr(first, name), getattr(qp, name)
            assert np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices)
    assert any(not p.contact.all() for p in plans)  # swing phases are among them


def _mixed_contact_tick(plans):
    return next(p for p in plans[10:] if not p.contact.all() and p.contact.any(axis=1).all())


def test_optimum_meets_the_projected_constraints_and_the_dynamics(ticks, centroidal_model):
    controller, plans = ticks
    plan = _mixed_contact_tick(plans)
    lin = plan.linearization
    result = solve_once(plan.qp, "clarabel", settings=TIGHT)
    assert result.status.value == "solved"
    xs, us = controller.formulation.builder.plan(result.x, lin, plan.contact)
    lins = centroidal_model.evaluate_horizon(lin.x_bar[:-1], lin.u_lin, DT_S)
    n = HORIZON
    v = (lins.foot_vel_world_mps.reshape(n, 12)
         + np.einsum("kij,kj->ki", lins.foot_vel_x.reshape(n, 12, 24), xs[:-1] - lin.x_bar[:-1])
         + np.einsum("kij,kj->ki", lins.foot_vel_u.reshape(n, 12, 24), us - lin.u_lin))
    np.testing.assert_allclose(v, plan.foot_vel_ref_world_mps.reshape(n, 12), rtol=0, atol=1e-9)
    pred = np.einsum("kij,kj->ki", lin.A, xs[:-1]) + np.einsum("kij,kj->ki", lin.B, us) + lin.c
    np.testing.assert_allclose(xs[1:], pred, rtol=0, atol=1e-9 * (1 + np.abs(xs).max()))
    swing = ~np.repeat(plan.contact, 3, axis=1)
    assert np.all(us[:, ix.FORCES][swing] == 0.0)


def _unprojected_optimum(controller, plan, centroidal_model):
    """The same problem without the projection, in absolute coordinates w = [x_k, u_k, ..., x_N]:
    dynamics, foot-velocity and zero-swing-force rows; the tracking cost and the barrier's
    quadratic model on the stance forces. Solved by Clarabel's own API."""
    cfg, lin = controller.config, plan.linearization
    n, nx, nu = HORIZON, 24, 24
    nv = (nx + nu) * n + nx
    xi = lambda k: slice((nx + nu) * k, (nx + nu) * k + nx)  # noqa: E731
    ui = lambda k: slice((nx + nu) * k + nx, (nx + nu) * (k + 1))  # noqa: E731
    lins = centroidal_model.evaluate_horizon(lin.x_bar[:-1], lin.u_lin, DT_S)
    dt, w = cfg.stage_dt_s, cfg.weights
    x_ref, u_ref = plan.x_ref, plan.u_ref
    P = np.zeros((nv, nv))
    q = np.zeros(nv)
    qs = 2 * dt * w.state_diagonal()
    r_qd = 2 * dt * controller._joint_velocity_weight()
    barrier = expand_force_barriers(lin.u_bar[:, :12].reshape(n, 4, 3), plan.contact,
                                    cfg.friction_coefficient,
                                    cfg.soft_contact.cone_regularization_n2,
                                    cfg.soft_contact.barrier, cfg.soft_contact.weight * dt)
    for k in range(n):
        P[xi(k), xi(k)] += np.diag(qs)
        q[xi(k)] -= qs * x_ref[k]
        u = ui(k)
        f = slice(u.start, u.start + 12)
        jv = slice(u.start + 12, u.stop)
        P[f, f] += 2 * dt * w.contact_force * np.eye(12)
        q[f] -= 2 * dt * w.contact_force * u_ref[k, :12]
        f_bar = lin.u_bar[k, :12]
        for foot in range(4):
            s = slice(f.start + 3 * foot, f.start + 3 * foot + 3)
            H = barrier.hess[k, foot]
            P[s, s] += H
            # model g'(f - f_bar) + 1/2 (f - f_bar)'H(f - f_bar): linear term g - H f_bar
            q[s] += barrier.grad[k, foot] - H @ f_bar[3 * foot:3 * foot + 3]
        P[jv, jv] += r_qd
        q[jv] -= r_qd @ u_ref[k, 12:]
    qt = 2 * w.terminal_factor * w.state_diagonal()
    P[xi(n), xi(n)] += np.diag(qt)
    q[xi(n)] -= qt * x_ref[n]
    rows, rhs = [], []

    def row_block(pairs, b):
        m = len(b)
        block = np.zeros((m, nv))
        for sl, M in pairs:
            block[:, sl] = M
        rows.append(block)
        rhs.append(b)

    row_block([(xi(0), np.eye(nx))], plan.qp.b[:24] + lin.x_bar[0])  # x_0 = x_measured
    for k in range(n):
        row_block([(xi(k + 1), np.eye(nx)), (xi(k), -lin.A[k]), (ui(k), -lin.B[k])], lin.c[k])
        Vx = lins.foot_vel_x[k].reshape(12, 24)
        Vu = lins.foot_vel_u[k].reshape(12, 24)
        v_rhs = (plan.foot_vel_ref_world_mps[k].ravel() - lins.foot_vel_world_mps[k].ravel()
                 + Vx @ lin.x_bar[k] + Vu @ lin.u_lin[k])
        row_block([(xi(k), Vx), (ui(k), Vu)], v_rhs)
        swing = np.flatnonzero(~np.repeat(plan.contact[k], 3))
        if swing.size:
            sel = np.zeros((swing.size, nu))
            sel[np.arange(swing.size), swing] = 1.0
            row_block([(ui(k), sel)], np.zeros(swing.size))
    A = np.vstack(rows)
    b = np.concatenate(rhs)
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-11
    sol = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(P), format="csc"), q, sp.csc_matrix(A), b,
                                 [clarabel.ZeroConeT(len(b))], s).solve()
    assert "Solved" in str(sol.status)
    wv = np.array(sol.x)
    return (np.array([wv[xi(k)] for k in range(n + 1)]), np.array([wv[ui(k)] for k in range(n)]))


def test_projected_optimum_equals_the_unprojected_problem(ticks, centroidal_model):
    controller, plans = ticks
    plan = _mixed_contact_tick(plans)
    xs_ref, us_ref = _unprojected_optimum(controller, plan, centroidal_model)
    result = solve_once(plan.qp, "clarabel", settings=TIGHT)
    xs, us = controller.formulation.builder.plan(result.x, plan.linearization, plan.contact)
    np.testing.assert_allclose(xs, xs_ref, rtol=0, atol=1e-6 * (1 + np.abs(xs_ref).max()))
    np.testing.assert_allclose(us, us_ref, rtol=0, atol=1e-5 * (1 + np.abs(us_ref).max()))


def _foot_rows_builder(controller):
    """A builder of the variant with joint velocities and foot-velocity rows kept, with the
    controller's builder's settings and its sampled patterns."""
    from mpc.chip_native_qp import ChipNativeQpBuilder
    from mpc.stage_layout import StageLayout

    b = controller.formulation.builder
    return ChipNativeQpBuilder(layout=StageLayout.chip_native_with_foot_rows(HORIZON),
                               patterns=controller._sample_patterns(), weights=b.weights,
                               stage_dt_s=b.stage_dt_s,
                               friction_coefficient=b.friction_coefficient,
                               max_normal_force_n=b.max_normal_force_n,
                               joint_velocity_weight=b.joint_velocity_weight, soft=b.soft)


def test_keeping_the_foot_rows_gives_the_same_optimum(ticks):
    """The variant with joint velocities and foot-velocity equality rows kept is the same problem:
    its optimum, mapped to full inputs, is the projected formulation's."""
    controller, plans = ticks
    plan = _mixed_contact_tick(plans)
    b = controller.formulation.builder
    rows = _foot_rows_builder(controller)
    qp_rows = rows.build(plan.qp.b[:24] + plan.linearization.x_bar[0], plan.linearization,
                         plan.contact, plan.x_ref, plan.u_ref)
    assert qp_rows.n_eq == 24 * (HORIZON + 1) + 12 * HORIZON and qp_rows.n_ineq == 0
    xs_r, us_r = rows.plan(solve_once(qp_rows, "clarabel", settings=TIGHT).x, plan.linearization,
                           plan.contact)
    xs, us = b.plan(solve_once(plan.qp, "clarabel", settings=TIGHT).x, plan.linearization,
                    plan.contact)
    np.testing.assert_allclose(xs_r, xs, rtol=0, atol=1e-6 * (1 + np.abs(xs).max()))
    np.testing.assert_allclose(us_r, us, rtol=0, atol=1e-5 * (1 + np.abs(us).max()))


@pytest.mark.parametrize("stages", [1, 3, 8])
def test_condensed_qp_has_the_same_optimum_in_both_layouts(ticks, stages):
    """The emulator's host-side condensing (neuro_solver.condensing) of a chip-native QP, solved by
    Clarabel and mapped back, is Clarabel's optimum of the QP itself, with and without the
    foot-velocity rows (the pattern fixed on the run's first QP, as the solver does)."""
    from neuro_solver.condensing import Condensing

    controller, plans = ticks
    plan = _mixed_contact_tick(plans)
    rows = _foot_rows_builder(controller)

    def with_rows(p):
        return rows.build(p.qp.b[:24] + p.linearization.x_bar[0], p.linearization, p.contact,
                          p.x_ref, p.u_ref)

    for first, qp in ((plans[0].qp, plan.qp), (with_rows(plans[0]), with_rows(plan))):
        condensing = Condensing(first, stages)
        reduced = condensing.reduce(qp)
        z = condensing.expand(solve_once(reduced, "clarabel", settings=TIGHT).x)
        z_ref = solve_once(qp, "clarabel", settings=TIGHT).x
        assert np.max(np.abs(z - z_ref)) <= 1e-9 * (1.0 + np.max(np.abs(z_ref)))
