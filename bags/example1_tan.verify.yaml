# Example-1, Tan et al. 2009: the global maximum is reached, and theta_hat keeps swinging with
# an amplitude of about delta J(theta*) = 0.02 * 10.409 = 0.208 (peak-to-peak 0.416 +-10 %).
require_global: true
checks:
  - {metric: final.mean_error, max: 0.1}
  - {metric: peak_to_peak.theta_hat, min: 0.375, max: 0.458}
