"""Evaluation, tables and figures from runs and evaluation CSVs."""
