# Profiles of the task pipeline (python -m gail_trainer.task_pipeline.job --task NAME --profile P,
# or ./run.sh --task NAME). --set key=value overrides any key.
#
# SAC (all three learners): many batched agents per update, as the thesis pipeline's expert.
# expert_budget: the most transitions the expert may take; it stops at a confirmed criterion.
# The primal-dual baseline and unconstrained SAC get the transitions the expert took (the same
# budget), or baseline_budget when it is > 0.
# demos: the expert's runs under Algorithm 2 (sampled actions, labelled with its mean), the distillers'
# data. recurrent_*: sequence BC of a GRU over the features; memoryless_*: BC of an MLP on s.
default:
  seed: 0
  num_envs: 64
  gradient_steps: 2
  batch_size: 512
  learning_rate: 0.001
  net_arch: [128, 128]
  gamma: 0.97
  buffer_size: 500000
  learning_starts: 5000
  normalize_reward: true
  expert_budget: 1500000
  baseline_budget: 0
  eval_every: 50000
  eval_runs: 100
  stop_on_criterion: true
  stop_margin: 0.0           # the confirmation on fresh seeds is the safety margin
  patience: 6                # stop after this many evaluations without a confirmed gain of
  patience_delta: 0.01       #   more than this (relative) in the objective (task with one)
  final_runs: 100
  demo_runs: 256
  demo_steps: 0              # 0: the task's run_steps
  demo_sampled: true         # demos execute the expert's sampled actions, labelled with its mean
  recurrent_memory: integrator  # integrator: units that can hold lambda exactly, an MLP head
                             #   (integrator_*); gru: a GRU over the features (recurrent_*)
  integrator_hidden: [128, 128]
  integrator_lr: 0.003       # each round's start; a cosine down to 1 % of it within the round
  integrator_epochs: 10      # BC epochs of the head (each as many pairs as the demos) between
                             #   two rounds (an evaluation, then a DAgger round)
  integrator_rounds: 11      # DAgger rounds at most; stops once criterion and imitation are met
  recurrent_hidden: 64
  recurrent_head: 128        # a tanh layer over [memory, features] before the action (0: none)
  recurrent_epochs: 60
  recurrent_lr: 0.003
  recurrent_batch: 64
  recurrent_chunk: 500       # truncated BPTT window; the hidden state is carried across windows
  recurrent_eval_every: 5
  objective_tolerance: 0.05  # a distiller stops only with its objective within this fraction
                             #   of the expert's (tasks with one), besides the criterion
  memoryless_epochs: 30
  memoryless_rounds: 4       # DAgger rounds of the memoryless learner
  dagger_runs: 64            # student runs labelled by the expert per DAgger round (0: BC only)
  graph_steps: 3000          # steps of each live-graph run (0: no graph stage)
  workers: 2                 # independent stages (the baselines, the distillers) side by side
  eta: true                  # print an ETA from short probes before the first stage
  torch_threads: 1
  deterministic: true        # evaluate every policy with its mean action
tiny:
  expert_budget: 20000
  num_envs: 16
  batch_size: 128
  net_arch: [32, 32]
  learning_starts: 1000
  buffer_size: 50000
  eval_every: 10000
  eval_runs: 8
  final_runs: 8
  demo_runs: 8
  demo_steps: 200
  integrator_hidden: [32, 32]
  integrator_epochs: 2
  integrator_rounds: 1
  recurrent_hidden: 16
  recurrent_epochs: 2
  recurrent_eval_every: 1
  recurrent_chunk: 100
  memoryless_epochs: 2
  memoryless_rounds: 1
  dagger_runs: 4
  graph_steps: 100
  eta: false
# benchmark: sized for half_cheetah_velocity (./run.sh --task half_cheetah_velocity --profile
# benchmark) to fit 60 min on this 2-core machine: SAC as the field runs it on MuJoCo (256x256,
# batch 256, lr 3e-4, gamma 0.99), one update per two transitions; the three learners at one
# fixed budget (baseline_budget > 0), side by side in three processes; no stop, the whole
# budget. More steps: --set expert_budget=N baseline_budget=N. The Lagrangian reward is not
# normalised here: divided by 1 + sum(lambda), with lambda up to 20, HalfCheetah's r_0 became too
# small a signal, and the expert had not started to run after 60k steps where the baselines had
# (docs/benchmark.md).
benchmark:
  normalize_reward: false
  num_envs: 8
  gradient_steps: 4
  batch_size: 256
  learning_rate: 0.0003
  net_arch: [256, 256]
  gamma: 0.99
  buffer_size: 300000
  learning_starts: 5000
  expert_budget: 100000
  baseline_budget: 100000
  eval_every: 20000
  eval_runs: 20
  stop_on_criterion: false
  final_runs: 100
  demo_runs: 64
  recurrent_memory: gru      # HalfCheetah's cost is 1[velocity > threshold], not linear in
                             #   its features: integrator units cannot be Algorithm 2 there
  recurrent_epochs: 20
  recurrent_eval_every: 5
  recurrent_chunk: 250
  memoryless_epochs: 10
  memoryless_rounds: 2
  dagger_runs: 16
  graph_steps: 0
  workers: 3
