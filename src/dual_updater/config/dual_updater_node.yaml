# dual_updater_node parameters
dual_updater_node:
  ros__parameters:
    task_config: ""
    eta: 0.0                   # 0: the task config's eta (0.1)
    epoch: 0                   # 0: the task config's T_0 (1)
    wait_lambda_subscribers: 1 # policy_node
