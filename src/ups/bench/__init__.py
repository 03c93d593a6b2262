"""Experiments that produce the paper's tables and figures, and their reports."""
