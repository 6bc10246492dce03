# Recurrent distillation profiles (train_distilled --kind recurrent --profile NAME; --set
# key=value overrides): sequence behavioural cloning of a GRU over the pose (recurrent.py).
default:
  hidden_size: 64            # GRU units
  head_hidden: 0             # > 0: a tanh layer of this width over [memory, input] before the logits
  region_inputs: true        # also feed 1[inside disc i] and the scaled distance to its edge
  directions: 16             # K direction bins of the categorical head, as the memoryless learner
  epochs: 16                 # passes over the training runs (whole runs, no truncation)
  batch_runs: 32             # runs per gradient step
  learning_rate: 0.01        # Adam
  lr_schedule: constant      # constant, or cosine: decays to 0 over the epochs
  ema_decay: 0.98            # exported and evaluated: this moving average of the weights (0: none)
  grad_clip: 1.0             # global gradient-norm clip
  holdout: 0.1               # fraction of the runs held out for the NLL
  eval_every_epochs: 8       # evaluate (criterion + imitation JS) every this many epochs and last
  stop_on_criterion: false   # true: end at the first evaluation that meets the criterion
                             # (and export it); epochs is then a budget
  eval_runs: 100             # evaluation protocol: runs x steps from uniform starts, lambda_0 = 0
  eval_steps: 5000
  js_max_runs: 1000          # imitation JS: at most this many runs a side (demos' own length)
  torch_threads: 1           # torch's and numpy's BLAS threads per process (gail_trainer.threads)
  seed: 0
# task_three_regions.yaml: the expert's own actions through 16 bins already miss that task's
# imitation JS limit (bench/distill_recurrent.py prints that floor), so 32 bins, and a tanh
# layer before the logits, which learnt that task's finer actions in half the epochs
three_regions:
  directions: 32
  head_hidden: 64
  epochs: 128
  eval_every_epochs: 16
