# The constrained navigation task of the thesis, chapter 3 (one file for every stage).
#
# world:        the square [0, size]^2, unit-vector actions scaled by step_length, positions
#               clipped to the square, and the regions. r_0 = objective_reward (a constant),
#               r_i = 1 while the agent is inside region i, requirement c_i on its time fraction.
# dual:         Algorithm 2: lambda_0 = 0, every `epoch` (T_0) steps
#               lambda <- [lambda - eta / T_0 * sum(r_i - c_i)]_+
# augmentation: Algorithm 1 training: lambda ~ U[0, lambda_max]^m per episode of
#               episode_steps; the policy observes (x/size, y/size, lambda/lambda_scale).
world:
  size: 10.0
  step_length: 0.5
  objective_reward: 0.0
  regions:
    - {name: red, center: [2.5, 7.5], radius: 2.0, requirement: 0.4}
    - {name: blue, center: [7.5, 2.5], radius: 2.0, requirement: 0.4}
dual:
  eta: 0.1
  epoch: 1
augmentation:
  lambda_max: 10.0
  lambda_scale: 10.0
  episode_steps: 40
