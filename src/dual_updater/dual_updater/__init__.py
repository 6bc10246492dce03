"""Dual dynamics of A-CRL execution (Algorithm 2) and the dual updater node."""
