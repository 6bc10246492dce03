"""Expert stage: the A-CRL expert (SAC on (s, lambda), Algorithm 1), the primal-dual baseline,
replay from bags, and the expert's demonstrations under Algorithm 2."""
