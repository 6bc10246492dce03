# sim_node parameters (ros2 run acrl_sim sim_node --ros-args --params-file THIS)
sim_node:
  ros__parameters:
    task_config: ""            # empty: the installed task.yaml (thesis values)
    mode: lockstep             # lockstep | free_running
    rate_hz: 50.0              # free_running only
    step_period: 0.1           # sim seconds per step (stamps and /clock)
    max_steps: 0               # 0: run until stopped
    seed: 0
    random_start: true
    start_x: 5.0
    start_y: 5.0
    wait_pose_subscribers: 1   # policy_node
    wait_reward_subscribers: 1 # dual_updater_node
    wait_action_publishers: 1  # policy_node
    wait_ready_subscribers: 0  # followers on /acrl/ready (acrl_sim.start_gate); launchers set it
    resend_after: 1.0
    exit_when_done: true
    exit_ack_timeout: 5.0      # before exiting, wait for every subscriber to have the last steps
