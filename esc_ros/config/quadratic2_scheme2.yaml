# Two parameters at once (beyond the paper): scheme-2 on a non-separable quadratic map
# J = 1 + 1/2 (theta - c)^T H (theta - c), H = [[-2, 0.8], [0.8, -1]], c = (0.5, -0.3),
# behind a first-order lag of 0.5 s, with small measurement noise. The dither frequencies are
# esc_ros.core.axes.propose_frequencies(2, 1.0): their sums and doubles lie above the set, and
# omega_l is below their difference, so the axes do not leak into each other.
/**/plant:
  ros__parameters:
    model: quadratic
    centre: [0.5, -0.3]
    peak: 1.0
    hessian: [-2.0, 0.8, 0.8, -1.0]
    lag_tau: 0.5
    noise_std: 0.0002
    x0: [0.0]
    dt: 0.1
    duration: 4000.0
/**/controller:
  ros__parameters:
    use_sim_time: true  # the lockstep plant owns /clock
    scheme: scheme2
    goal: maximize
    axis_names: [x1, x2]
    omega: [1.0, 1.8]
    a0: 0.1
    theta_hat0: 0.0
    k: 1.0
    omega_h: 0.2
    omega_l: 0.1
    decay_rate: 0.002
    gamma: 200.0
/**/recorder:
  ros__parameters:
    use_sim_time: true
