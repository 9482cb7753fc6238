# Example-2, scheme-1: passes the local maximum at 2.76658 and heads for theta* = -3.59205.
# (Slower than the paper shows; see the README.)
require_global: true
max_error: 5%
