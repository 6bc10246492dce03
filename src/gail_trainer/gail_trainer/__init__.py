"""Offline trainers: the A-CRL expert (SAC) and its GAIL distillation, and the evaluation."""
