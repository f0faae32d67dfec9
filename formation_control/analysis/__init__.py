"""Metrics, tables (:mod:`.metrics`) and the paper's figures (:mod:`.figures`) of a run.

Both work on a :class:`~formation_control.core.recording.RunArrays`, from the engine or read
from any bag (:func:`formation_control.bag.read_run`); neither imports rclpy.
"""

from formation_control.analysis.figures import comparison_figures, figures
from formation_control.analysis.metrics import (
    comparison_table,
    metrics,
    position_errors,
    settling_time,
    summary_text,
    tracking_errors,
)

__all__ = ['comparison_figures', 'comparison_table', 'figures', 'metrics', 'position_errors',
           'settling_time', 'summary_text', 'tracking_errors']
