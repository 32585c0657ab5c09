# Simulated 2-finger gripper arm in end-effector space (mocap target, slide-joint fingers).
type: sim
physics_timestep: 0.004
gripper_pwm:              # servo pulse width (us): open .. closed, mapped linearly to finger opening
  open_us: 1000
  closed_us: 2000
