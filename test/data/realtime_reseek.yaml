# A plant on the wall clock (the realtime plant at 50 Hz, a 50 ms lag, a little noise) whose
# optimum moves from 2.0 to 2.8 at 11 s; the controller settles, notices the drop and seeks
# again. What test_realtime_replay.py records, replays, verifies and plots.
/**/plant:
  ros__parameters:
    mode: realtime
    model: static_map
    polynomial: [1.0, 4.0, -1.0]
    lag_tau: 0.05
    dt: 0.02
    duration: 22.0
    noise_std: 0.002
    seed: 3
    shift_at: 11.0
    shift: 0.8
/**/controller:
  ros__parameters:
    scheme: scheme2
    omega: 6.0
    k: 2.0
    omega_h: 1.0
    omega_l: 1.0
    decay_rate: 0.6
    gamma: 8.0
    a0: 0.4
    theta_hat0: 0.5
    settle_amplitude: 0.03
    reseek_drop: 0.1
    input_timeout: 1.0
