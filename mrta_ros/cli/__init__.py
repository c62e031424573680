"""The ``mrta`` command line (``main``); ``python -m mrta_ros.cli`` runs it too.

Re-exported for callers of the former ``mrta_ros.cli`` module: ``main``, ``emit``,
``print_table``, ``default_scenario_path``.
"""
from ..core.scenario import default_scenario_path
from ..reports.output import emit, print_table
from .main import main

__all__ = ["main", "emit", "print_table", "default_scenario_path"]
