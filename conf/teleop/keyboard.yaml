# Terminal keys (works over ssh -t). w/s a/d r/f jog x y z, q/e i/k j/l rotate, o/c gripper,
# space clutch, n start, v save, x discard, y mark success, Q quit.
type: keyboard
step_m: 0.01
step_rad: 0.05
discard_failed: false
realtime: true            # pace simulated time at wall speed for a person
