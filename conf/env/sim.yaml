# MuJoCo simulation of the arm, its two cameras and the task's objects (deterministic, simulated time).
defaults:
  - /robot@robot: sim
  - /camera@cameras: sim
  - _self_

control_hz: 10            # control ticks per second (actions, recording)
n_obs_steps: 2            # frames per get_obs
action_horizon_s: 2.0     # actions timestamped further ahead than this are dropped
render: true              # false: state-only (no cameras), for fast tests
seed: 0                   # per-episode seeds derive from it
latency:
  robot_action_s: 0.0     # the simulated arm lags its commands by this much, and actions are sent this early
  robot_obs_s: 0.0        # subtract from robot state timestamps
safety:
  workspace_low: [-0.3, -0.35, 0.01]
  workspace_high: [0.3, 0.35, 0.4]
  max_translation_per_step: 0.05   # m per control step (0.5 m/s at 10 Hz)
  max_rotation_per_step: 0.3       # rad per control step
  max_nonfinite_per_episode: 10    # NaN/inf actions are rejected (arm holds); one more raises
