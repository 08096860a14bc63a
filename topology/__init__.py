"""Case files: the TOML format, its validation, shipped cases and the MATPOWER loader."""

from topology.case import Case
from topology.errors import TopologyError
from topology.load import load_case, shipped_cases

__all__ = ["Case", "TopologyError", "load_case", "shipped_cases"]
