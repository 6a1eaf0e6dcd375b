"""Posterior analysis: ArviZ conversion, summaries, metrics, exact posteriors, plots."""
