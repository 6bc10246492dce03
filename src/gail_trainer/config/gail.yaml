# GAIL distillation profiles (train_gail --profile NAME; --set key=value overrides).
#
# default: BC warm start, then GAIL with a categorical direction policy linear in a tile coding
#          of the position, many batched learners, a lambda-free discriminator on large equal
#          batches with a replay of recent rollouts, small target-KL PPO steps at gamma 0.999;
#          exports the best evaluated checkpoint, the warm start included.
# plain:   GAIL as in the thesis / imitation's tutorial: an MLP learner, no warm start, no
#          gradient penalty, no input normalisation, no demo resets, one learner per few hundred
#          steps of PPO.
# scratch: the default learner and discriminator from scratch (Algorithm 3 as written): a
#          learning rate decaying from 1e-2 to 1e-4 over 3M steps, held to 5M, then 3e-5; the
#          actor's tiles stepped per state (actor_step: natural); the thesis's 15M learner steps
#          as a budget, ended at the first confirmed evaluation that meets the criterion.
# myopic:  scratch with gamma 0 and a discriminator that also reads the tiles (disc_tilings 4).
# polish:  the default at a learning rate of 3e-5 for 300k steps with a discriminator that also
#          reads the tiles, started from a distilled pi(s) (init_policy) instead of BC, no BC term.
default:
  total_steps: 600000        # learner env transitions (all learners together)
  directions: 16             # K direction bins of the categorical policy
  num_envs: 64               # learners stepped together
  episode_steps: 1000        # learner episode length (truncation, bootstrapped), as the demos'
  reset_from_demos: 0.0      # P(episode starts at a demonstrated (s, lambda)), else uniform, lambda 0
  burn_in: 0                 # steps dropped at the start of every demo run
  # PPO learner
  learning_rate: 0.0001      # small: the warm-started policy is close already
  lr_knots: []               # [[step, rate], ...]: the rate goes log-linearly from learning_rate
                             #   at step 0 through each, then is held at the last ([]: constant)
  n_steps: 256               # per learner per rollout (64 x 256 = 16,384 transitions)
  batch_size: 1024
  n_epochs: 2
  gamma: 0.999               # a stay in a region lasts about 190 steps
  gamma_knots: []            # [[step, gamma], ...]: from each step on, that discount
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  target_kl: 0.002           # > 0: PPO stops an update once the KL to the old policy exceeds it
  net_arch: [64, 64]         # the critic's hidden layers
  actor_net_arch: []         # the actor's hidden layers ([] with tiles: logits linear in them)
  tilings: 4                 # > 0: the networks read a tile coding of the position, this many grids
  tile_cells: 25             # cells a side of each tile grid (0.4 wide on the thesis square)
  actor_step: adam           # natural: the tile actor's step per state (TileNaturalStep)
  critic_sees_lambda: false  # asymmetric actor-critic: the value net also sees lambda (tilings 0)
  # discriminator
  reward_form: logit         # gail: -log(1 - D); logit: log D - log(1 - D)
  disc_net_arch: [64, 64]
  disc_tilings: 0            # > 0: D's first layer also reads a tile coding of the position,
  disc_tile_cells: 25        #   this many grids of this many cells a side (as the learner's)
  disc_learning_rate: 0.001
  disc_updates: 64           # minibatch updates per rollout
  disc_batch_size: 8192      # per side (expert and learner batches are equal)
  disc_replay: 8             # D's learner side: the pairs of this many recent rollouts
  grad_penalty: 0.0
  normalize_inputs: true
  disc_sees_lambda: false    # D(s, a, lambda): lambda from the dual dynamics of the run (see gail.py)
  disc_sees_action: true     # false: a state-only discriminator D(s[, lambda])
  disc_sees_time: false      # D also sees the step of the run (learner episodes = demo runs)
  # behavioural-cloning warm start (0 epochs: none)
  init_policy: ""            # a distilled pi(s) file to start from instead of BC (bc_epochs 0)
  bc_epochs: 30
  bc_batch_size: 1024
  bc_learning_rate: 0.01     # the tile learner's; 0.001 for an MLP actor
  bc_anchor_updates: 16      # BC minibatch steps (at PPO's learning rate) after every rollout
  # evaluation (same evaluate() as the expert) and occupancy JS to the demos
  eval_every: 100000
  eval_runs: 100
  eval_steps: 5000
  js_runs: 1000              # imitation JS: at most this many learner runs (of the demos' length)
                             # against as many demo runs, yardstick two such demo halves
  keep_best: true            # export the best evaluated checkpoint (the warm start included)
  confirm_top: 3             # keep_best: the best this many evaluations, and the start, are
  confirm_repeats: 4         #   evaluated again on this many seeds; the best there is exported
                             #   (0: the best single evaluation)
  stop_on_criterion: false   # true: end at the first evaluation that meets the criterion and
                             #   whose confirmation (confirm_repeats, fresh seeds) meets it too;
                             #   that checkpoint is exported (total_steps is then a budget)
  stop_margin: 0.0           #   both with at least this selection margin (0: the criterion)
  average_from: 0            # > 0: from this learner step on, evaluations and the export use
  average_decay: 0.99        #   a moving average of the actor's weights (this decay per rollout)
  torch_threads: 1           # torch's and numpy's BLAS threads per process (gail_trainer.threads)
  seed: 0
plain:
  bc_anchor_updates: 0
  gamma: 0.99
  target_kl: 0.0
  reward_form: gail
  disc_replay: 1
  tilings: 0                 # the thesis's learner: an MLP on the position
  actor_net_arch: [64, 64]
  bc_learning_rate: 0.001
  num_envs: 8
  episode_steps: 200
  learning_rate: 0.0003
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  ent_coef: 0.0
  disc_learning_rate: 0.0003
  disc_updates: 2
  disc_batch_size: 256
  grad_penalty: 0.0
  normalize_inputs: false
  disc_sees_lambda: false
  bc_epochs: 0
  keep_best: false
thesis:                      # the thesis's scale: plain GAIL for 15M learner steps
  bc_anchor_updates: 0
  gamma: 0.99
  target_kl: 0.0
  reward_form: gail
  disc_replay: 1
  tilings: 0                 # the thesis's learner: an MLP on the position
  actor_net_arch: [64, 64]
  bc_learning_rate: 0.001
  total_steps: 15000000
  num_envs: 8
  episode_steps: 200
  learning_rate: 0.0003
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  disc_learning_rate: 0.0003
  disc_updates: 2
  disc_batch_size: 256
  grad_penalty: 0.0
  normalize_inputs: false
  disc_sees_lambda: false
  bc_epochs: 0
  keep_best: false
  eval_every: 500000
scratch: &scratch            # GAIL from scratch: Algorithm 3 as written (no warm start, no BC term)
  bc_epochs: 0
  bc_anchor_updates: 0
  total_steps: 15000000      # the thesis's learner budget
  learning_rate: 0.01        # large steps to learn from nothing: the learner swings between
  lr_knots:                  #   the discs until the rate has decayed to about 1e-4 (3M steps);
    - [3000000, 1.0e-4]      #   held there, the JS falls but the shares oscillate about the
    - [5000000, 1.0e-4]      #   expert's; at 3e-5 that fixed point is stable
    - [6000000, 3.0e-5]
  n_epochs: 4
  target_kl: 0.05
  gamma: 0.99
  actor_step: natural        # rare states move as far per rollout as frequent ones
  eval_every: 500000
  stop_on_criterion: true    # 15M is a budget: export the first confirmed evaluation that meets it
myopic:                      # scratch with a myopic learner (gamma 0: its advantage is D's logit
  <<: *scratch               #   less its mean at the position, so it learns the expert's
  gamma: 0.0                 #   directions where it goes) and a discriminator that also reads
  disc_tilings: 4            #   the tile coding of the position
polish:                      # fine-tune a distilled pi(s) by GAIL alone: --set init_policy=F.json
  bc_epochs: 0               #   (no warm start, no BC term) at the small rate at which these
  bc_anchor_updates: 0       #   updates hold the expert's occupancy (docs/experiments, "Polishing a
  learning_rate: 3.0e-5      #   from-scratch export"), with myopic's discriminator
  disc_tilings: 4
  total_steps: 300000
