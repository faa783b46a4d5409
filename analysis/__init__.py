"""Analyze: what is computed from a log, metrics, reports, figures, the paper's reproductions."""
