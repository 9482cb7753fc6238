# Example-1, scheme-2 (Section 4): within 0.05 % of theta*, within 1 % by about 2 600 s
# (+10 %), dither and theta swing attenuated below 1e-3.
max_error: 0.05%
band: 1%
settle_by: 2860
max_amplitude: 1.0e-3
max_swing: 1.0e-3
require_global: true
