# policy_node parameters (set policy_file on the command line: -p policy_file:=out/quick/expert.json)
policy_node:
  ros__parameters:
    policy_file: ""
    task_config: ""
    deterministic: false       # the thesis samples actions
    seed: 0
    wait_action_subscribers: 1 # sim_node
