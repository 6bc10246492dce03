"""World model of the A-CRL navigation task, gymnasium environments, the simulator node, the
topic contract and the graph launcher.
"""
