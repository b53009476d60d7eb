//! Per-flight reports: flights.csv, report.json, report.md, report.html.
