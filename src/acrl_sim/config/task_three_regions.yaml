# A task beyond the thesis: three regions with requirements other than 0.4 (0.3, 0.3, 0.2).
# Same world and dual dynamics as task.yaml; every stage takes it with --task-config (the
# criteria come from each region's requirement). Green lies between red and blue, on the way
# from one to the other, so the requirements leave slack: with three separate discs (green at
# (7.5, 7.5)) all three constraints bind, lambda never reaches 0, and every run's fraction is
# c_i - lambda_T / (eta T), just below c_i (measured: 0.2956 / 0.2954 / 0.1988).
world:
  size: 10.0
  step_length: 0.5
  objective_reward: 0.0
  regions:
    - {name: red, center: [2.5, 7.5], radius: 2.0, requirement: 0.3}
    - {name: blue, center: [7.5, 2.5], radius: 2.0, requirement: 0.3}
    - {name: green, center: [5.0, 5.0], radius: 1.5, requirement: 0.2}
dual:
  eta: 0.1
  epoch: 1
augmentation:
  lambda_max: 10.0
  lambda_scale: 10.0
  episode_steps: 40
