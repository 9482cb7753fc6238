# Example-2, Tan et al. 2009: the global maximum is reached, and theta keeps oscillating with
# an amplitude of about 1 (the paper: delta J(theta*) = 1.085) even with a small dither.
require_global: true
checks:
  - {metric: final.mean_error, max: 0.1}
  - {metric: peak_to_peak.theta, min: 1.8}
