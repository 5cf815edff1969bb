"""Collision probabilities: the Laplace weight posterior (report section 4), Monte-Carlo labels, the GP
baseline, the tracked distance field, the Monte-Carlo oracle and calibration scores."""
