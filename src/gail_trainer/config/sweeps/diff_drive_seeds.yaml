# A task-API sweep: diff_drive's task pipeline (three learners, evaluation, demos, both
# lambda-free distillers) for three seeds, one Ray Tune trial each.
#   ros2run gail_trainer sweep --grid src/gail_trainer/config/sweeps/diff_drive_seeds.yaml
# Keys of set and grid here: task.config (a task file) and job.<key> (a task-pipeline profile
# key, src/gail_trainer/config/task_pipeline.yaml).
name: diff_drive_seeds
task: diff_drive
profile: default
seeds: [0, 1, 2]
set: {}
grid: {}
