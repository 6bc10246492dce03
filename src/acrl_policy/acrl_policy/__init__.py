"""The policy file format (weights + JSON, no pickle) and the policy node serving expert or
distilled policies.
"""
