# A-CRL expert training profiles (train_expert --profile NAME; --set key=value overrides).
#
# default: many batched agents per update, small networks, a few updates per vector step;
#          stops at the first evaluation that meets the criterion.
# thesis:  the thesis recipe: SB3 SAC defaults on one environment, 1M steps (about 4 h here).
default:
  total_steps: 600000        # env transitions (all agents together)
  num_envs: 64               # agents stepped together by RegionsVecEnv
  gradient_steps: 2          # SAC updates per vector step
  batch_size: 512
  learning_rate: 0.001
  net_arch: [64, 64]
  gamma: 0.97
  normalize_reward: true     # r_lambda / (sum(lambda) + 0.1): same maximiser, see envs.py
  buffer_size: 300000
  learning_starts: 5000
  eval_every: 25000          # env transitions between evaluations
  eval_runs: 100
  eval_steps: 5000
  eval_deterministic: false  # the thesis samples actions
  stop_on_criterion: true
  stop_margin: 0.005         # stop once mean >= 0.405 and worst >= 0.395 (fresh-seed safety)
  export_reached: true       # export the first evaluation that met it (where a stop would
                             # stop); training on past it only extends the curve. false: the last
  torch_threads: 1           # torch's and BLAS threads; 2 threads make SB3 SAC about 4x slower here
  seed: 0
thesis:
  total_steps: 1000000
  num_envs: 1
  gradient_steps: 1
  batch_size: 256
  learning_rate: 0.0003
  net_arch: [256, 256]
  gamma: 0.99
  normalize_reward: false
  buffer_size: 1000000
  learning_starts: 100
  eval_every: 50000
  eval_runs: 100
  eval_steps: 5000
  eval_deterministic: false
  stop_on_criterion: false
  stop_margin: 0.0
  export_reached: false      # the thesis exports the policy at the end of its budget
  torch_threads: 1
  seed: 0
