# Example-1, scheme-1 (Section 4): within 0.05 % of theta* (the paper: about 0.035 %), within
# 1 % by about 3 100 s (+10 %), dither and theta swing attenuated below 1e-3.
max_error: 0.05%
band: 1%
settle_by: 3410
max_amplitude: 1.0e-3
max_swing: 1.0e-3
require_global: true
