"""Evaluation statistics and the results file of the kitchen study (issue 6)."""
