"""Measured and simulated data: transfer-function measurements (files in and out,
the H1 estimate from time series) and simulated measurements of a model."""
