# The feasibility frontier of the requirement level (issue 13): the thesis's two discs with the
# same requirement c in both, for c from easy to beyond what the task allows, three seeds. Each
# trial trains the A-CRL expert (stopping at its per-run criterion, or at the budget) and the
# primal-dual baseline, and evaluates both over 100 runs x 5,000 steps under Algorithm 2.
#
#   ros2run gail_trainer sweep --grid src/gail_trainer/config/sweeps/frontier.yaml
#
# Budget: the quick profile's, with the expert capped at 300,000 steps (it met c = 0.4 at
# about 100,000 in the quick and thesis-scale runs) and 100,000 baseline steps.
name: frontier
profile: quick
stages: [expert, baseline]
seeds: [0, 1, 2]
set:
  expert.total_steps: 300000
  job.baseline_steps: 100000
grid:
  task.requirement: [0.30, 0.35, 0.40, 0.45, 0.48]
