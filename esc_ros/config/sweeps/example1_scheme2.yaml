# The paper's Example-1 with scheme-2 (Section 4's gains otherwise), on a noisy plant
# (sigma 0.05, 0.5 % of J*): how the decay rate lambda' and gamma of eq. (13) trade the time
# to 1 % against the steady oscillation, over 32 noise seeds. `esc_ros sweep` of this file
# gives the README's figure.
base: esc_ros/config/example1_scheme2.yaml
duration: 6000
dt: 0.1
set:
  plant.noise_std: 0.05
grid:
  controller.gamma: [4.0, 8.0, 16.0]
  controller.lambda_prime: [2.5, 5.0, 10.0]
seeds: 32
