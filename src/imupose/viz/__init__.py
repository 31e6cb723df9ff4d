"""Figures (matplotlib, Agg backend); one module per figure."""

from imupose.viz.calibration import intrinsics_figure
from imupose.viz.fusion_figure import per_view_responses, plot_fusion_example

__all__ = ["intrinsics_figure", "per_view_responses", "plot_fusion_example"]
