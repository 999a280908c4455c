"""The default Rerun layout saved in every run recording, so `rerun run.rrd` opens readably at
1600x900: the 3D view (camera following the base) over tabs of the gait, events and run info on
the left; on the right, tabs of time-series grids, one tab per topic (tracking, cost,
violation, solver and chip, contacts), one plot per quantity with its commanded twin
(`cmd_` keys, drawn grey) in it, and no legend over the data: each plot's title names it.
The drawing and screenshots: docs/recording.md.
"""

from __future__ import annotations

from collections.abc import Iterable

import rerun.blueprint as rrb

METRICS_ROOT = "metrics"
UNGROUPED_METRICS = "other"
WORLD_ROOT = "world"
BASE_ENTITY = "world/robot/base"
CONTACTS_ROOT = "contacts"
EVENTS_ENTITY = "events"
RUN_INFO_ENTITY = "run/info"
COMMAND_PREFIX = "cmd_"  # tracking/cmd_vx_mps is plotted with tracking/vx_mps
# Tabs of metric groups (a scalar key's first path part), in this order; other groups get a tab each.
# With a shadow reference a run logs 8 cost and 9 violation keys: one tab for both gave 20 plots of
# about 70 px at 1600x900, so each has its own, and the reference solver's counters go with the
# solver's.
TABS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("tracking", ("tracking", "base")),
    ("cost", ("cost",)),
    ("violation", ("violation",)),
    ("solver & chip", ("solver", "chip", "reference")),
    ("contacts", ("contact", "plan")),
)
GRID_COLUMNS = 2  # plots per row: at 1600x900 each is about 480 x 200 px with up to 8 in a tab
WIDE_GRID_COLUMNS = 3  # for a tab of more than 8 plots: 9 give about 320 x 250 px each
MAX_PLOTS_IN_TWO_COLUMNS = 8


def metric_group(key: str) -> str:
    """The group a scalar key belongs to: its first path part."""
    head, sep, _ = key.partition("/")
    return head if sep else UNGROUPED_METRICS


def plots(keys: Iterable[str]) -> list[tuple[str, list[str]]]:
    """(title, keys) of one plot each: a quantity with its commanded twin when it has one."""
    keys = list(keys)
    present = set(keys)
    out: list[tuple[str, list[str]]] = []
    for key in keys:
        head, _, name = key.rpartition("/")
        if name.startswith(COMMAND_PREFIX) and f"{head}/{name[len(COMMAND_PREFIX):]}" in present:
            continue  # drawn with its measured twin
        twin = f"{head}/{COMMAND_PREFIX}{name}" if head else f"{COMMAND_PREFIX}{name}"
        if twin in present:
            out.append((f"{key} (grey: {COMMAND_PREFIX}{name})", [key, twin]))
        else:
            out.append((key, [key]))
    return out


def _view(title: str, keys: list[str]) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=f"/{METRICS_ROOT}", name=title,
                              contents=[f"/{METRICS_ROOT}/{k}" for k in keys],
                              plot_legend=rrb.PlotLegend(visible=False))


def build_blueprint(scalar_keys: Iterable[str]) -> rrb.Blueprint:
    """The default layout (the 3D camera following `world/robot/base`) for a recording whose
    scalars have these keys (every key passed to `RunRecorder.log_tick` so far)."""
    groups: dict[str, list[str]] = {}
    for key in scalar_keys:
        groups.setdefault(metric_group(key), []).append(key)
    tabs = list(TABS) + [(g, (g,)) for g in groups if not any(g in gs for _, gs in TABS)]
    series_tabs = []
    for name, members in tabs:
        keys = [k for g in members for k in groups.get(g, [])]
        if keys:
            views = [_view(t, ks) for t, ks in plots(keys)]
            columns = GRID_COLUMNS if len(views) <= MAX_PLOTS_IN_TWO_COLUMNS else WIDE_GRID_COLUMNS
            series_tabs.append(rrb.Grid(*views, grid_columns=columns, name=name))
    if not series_tabs:
        series_tabs.append(rrb.TimeSeriesView(origin=f"/{METRICS_ROOT}", name="metrics"))

    eye = rrb.EyeControls3D(tracking_entity=f"/{BASE_ENTITY}")
    spatial = rrb.Spatial3DView(origin=f"/{WORLD_ROOT}", name="robot", eye_controls=eye)
    bottom = rrb.Tabs(
        rrb.StateTimelineView(origin=f"/{CONTACTS_ROOT}", name="gait (contacts)"),
        rrb.TextLogView(origin=f"/{EVENTS_ENTITY}", name="events"),
        rrb.TextDocumentView(origin=f"/{RUN_INFO_ENTITY}", name="run info"),
    )
    # half the height for the gait: its eight rows (measured and planned, four feet) fit at 900 px
    left = rrb.Vertical(spatial, bottom, row_shares=[1, 1])
    right = rrb.Tabs(*series_tabs)
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
    )
