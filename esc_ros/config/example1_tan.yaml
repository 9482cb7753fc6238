# Section 4, Example-1: baseline Tan et al. 2009 (amplitude decays on its own).
# Parameter values exactly as stated in the paper; normalized gains are converted
# as w_h = w delta w'_H, w_l = w delta w'_L, k = w delta K', lambda = w delta eps lambda'.
/**/plant:
  ros__parameters:
    model: example
    example: 1
    dt: 0.1
    duration: 10000.0
    x0: [0.0, 0.0]
/**/controller:
  ros__parameters:
    use_sim_time: true  # the lockstep plant owns /clock
    scheme: tan
    goal: maximize
    omega: 0.1
    delta: 0.02
    epsilon: 0.1
    a0: 1.0
    theta_hat0: -1.0
/**/recorder:
  ros__parameters:
    use_sim_time: true
