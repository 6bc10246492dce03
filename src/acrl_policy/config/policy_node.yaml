# policy_node parameters (set policy_file on the command line: -p policy_file:=out/quick/expert.json)
policy_node:
  ros__parameters:
    policy_file: ""
    task_config: ""
    deterministic: false       # the thesis samples actions
    seed: 0
    wait_action_subscribers: 1 # sim_node
    expect_kind: ""            # expert / distilled / recurrent: refuse any other file
    step_period: 0.1           # as sim_node's: a pose stamped t * step_period is step t
