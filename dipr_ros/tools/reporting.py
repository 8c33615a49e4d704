"""Moved to dipr_ros.io.reporting (also used below the tools); importable from here as before."""

from ..io.reporting import Progress, rss_mib, write_json

__all__ = ["Progress", "rss_mib", "write_json"]
