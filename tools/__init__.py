"""Operator tools over the bus and over recorded runs: diagnostics, plots, reports."""
