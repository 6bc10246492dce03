"""Distillation stage: the demonstrations into lambda-free policies (GAIL into pi(s), Algorithm
3; sequence BC of the recurrent policy over the pose) and the tabular occupancy bound."""
