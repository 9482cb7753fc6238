# Example-2, scheme-2: global maximum, within 0.2 % of theta* = -3.59205 by 15 000 s.
require_global: true
max_error: 0.2%
