"""The pipeline for any task of the API (``acrl_sim.tasks``): the three SAC learners, Algorithm 2
evaluation with the objective, demos, the lambda-free distillers, the report and the job."""
