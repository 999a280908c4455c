"""The default layout gives every plot a readable size at 1600x900 (issue 27: ten stacked views
got about 60 px each; a first tabbed layout put 20 plots of about 70 px in one tab)."""

from __future__ import annotations

import math

import rerun.blueprint as rrb

from experiments.recording.blueprint import build_blueprint

# The scalar keys of `quadmpc walk --reference piqp` (OSQP), as its recording holds them.
TRACKING = ["tracking/vx_mps", "tracking/cmd_vx_mps", "tracking/vy_mps", "tracking/cmd_vy_mps",
            "tracking/yaw_rate_radps", "tracking/cmd_yaw_rate_radps", "tracking/speed_error_mps",
            "base/height_m", "base/roll_rad", "base/pitch_rad"]
COST = [f"cost/{k}" for k in ("gap_rel", "plan_gap_rel", "feasible_objective", "feasible_point_violation",
                              "objective", "reference_objective", "distance_rel", "u0_distance")]
VIOLATION = [f"violation/{k}" for k in (
    "eq", "initial_state", "dynamics", "foot_velocity_mps", "friction_cone_n", "force_bound_n",
    "joint_velocity_bound_radps", "joint_angle_bound_rad", "relative")]
SOLVER = ["solver/solve_time_ms", "solver/tick_time_ms", "solver/iterations", "solver/primal_residual",
          "solver/failed", "reference/solve_time_ms", "reference/iterations", "reference/failed"]
CONTACTS = ["contact/slip_speed_max_mps", "plan/cone_violation_n", "plan/unilateral_violation_n"]
KEYS = TRACKING + COST + VIOLATION + SOLVER + CONTACTS

# What of 1600x900 the right-hand tabs get: 3/5 of the width, the height less the viewer's top bar,
# the tab strip and the time panel's bar (about 90 px, measured on the screenshots in
# docs/recording.md), and each plot's own title row (about 20 px).
PLOT_AREA_PX = (1600 * 3 / 5, 900 - 90)
TITLE_PX = 20


def _series_tabs() -> list[rrb.Grid]:
    root = build_blueprint(KEYS).root_container
    _left, right = root.contents
    return list(right.contents)


def test_every_key_is_plotted_once_in_a_tab_of_its_topic():
    tabs = {g.name: g for g in _series_tabs()}
    assert list(tabs) == ["tracking", "cost", "violation", "solver & chip", "contacts"]
    plotted = {k for g in tabs.values() for v in g.contents for k in v.contents}
    assert plotted == {f"/metrics/{k}" for k in KEYS}
    assert len(tabs["tracking"].contents) == 7  # three commands share their measured twin's plot


def test_each_plot_is_at_least_300_by_150_px_at_1600x900():
    for grid in _series_tabs():
        columns = grid.grid_columns
        rows = math.ceil(len(grid.contents) / columns)
        width, height = PLOT_AREA_PX[0] / columns, PLOT_AREA_PX[1] / rows - TITLE_PX
        assert width >= 300 and height >= 150, (grid.name, len(grid.contents), columns, width, height)
