"""``msmctl report``: tables and figures from a directory of run files."""

from msmctl.report.document import Report, write_report
from msmctl.report.tables import FORMATS, Table, format_tables

__all__ = ["FORMATS", "Report", "Table", "format_tables", "write_report"]
