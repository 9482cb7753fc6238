# Example-1, scheme-2 on a noisy plant whose optimum moves (beyond the paper): settle and hold
# once the amplitude is below 0.02, seek again when the held output level falls by 0.05.
# The plant's optimum moves from 0.87577 to 1.17577 at t = 8000 s. A coarse step (1 s) keeps
# a live run short; the noise is scaled down with it (fewer samples per second).
/**/plant:
  ros__parameters:
    model: example
    example: 1
    dt: 1.0
    duration: 14000.0
    x0: [0.0, 0.0]
    noise_std: 0.02
    seed: 5
    shift_at: 8000.0
    shift: 0.3
/**/controller:
  ros__parameters:
    use_sim_time: true  # the lockstep plant owns /clock
    scheme: scheme2
    goal: maximize
    omega: 0.1
    delta: 0.02
    epsilon: 0.1
    a0: 1.0
    theta_hat0: -1.0
    k_prime: 15.0
    omega_h_prime: 15.0
    omega_l_prime: 5.0
    lambda_prime: 5.0
    gamma: 8.0
    settle_amplitude: 0.02
    reseek_drop: 0.05
/**/recorder:
  ros__parameters:
    use_sim_time: true
