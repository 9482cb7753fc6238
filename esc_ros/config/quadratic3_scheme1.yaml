# Three parameters at once (beyond the paper): scheme-1 (Kalman gradient estimate, one pair
# of states per axis) on a non-separable 3-D quadratic map behind a 0.5 s lag, small noise.
# Frequencies: esc_ros.core.axes.propose_frequencies(3, 1.0).
/**/plant:
  ros__parameters:
    model: quadratic
    centre: [0.5, -0.3, 0.8]
    peak: 1.0
    hessian: [-2.0, 0.5, 0.0, 0.5, -1.5, 0.3, 0.0, 0.3, -1.0]
    lag_tau: 0.5
    noise_std: 0.0002
    x0: [0.0]
    dt: 0.1
    duration: 4000.0
/**/controller:
  ros__parameters:
    use_sim_time: true  # the lockstep plant owns /clock
    scheme: scheme1
    goal: maximize
    omega: [1.0, 1.4, 1.8]
    a0: 0.1
    theta_hat0: 0.0
    k: 1.0
    omega_h: 0.2
    omega_l: 0.1
    decay_rate: 0.002
    gamma: 10.0
/**/recorder:
  ros__parameters:
    use_sim_time: true
