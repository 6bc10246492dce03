"""Evaluation and report stage: rollouts under Algorithm 2 and the criteria, the comparison of
a distilled policy with its expert, the thesis's figures, and the main job's report."""
