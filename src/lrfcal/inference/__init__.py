"""Calibration: numpyro model, samplers (NUTS, emcee, MAP/Laplace), diagnostics."""
