# A Meta Quest controller through the oculus_reader app (README: "Meta Quest teleoperation").
# Move: the arm follows; B held: clutch; trigger: gripper; A: start, again: save; joystick click: discard.
# teleop.source=adb (live; teleop.serial / teleop.address=IP:5555) or a capture file (replayed).
# Poses are relative to the headset: keep it still (on a stand), or hold B while you move your head.
# Knobs and defaults: diffusion_framework/env/teleop/quest.py (QuestTeleopConfig).
defaults:
  - /schema/teleop/quest@_here_
  - _self_
  - optional quest_calibration: default   # lab/teleop/quest_calibration/default.yaml, or teleop/quest_calibration=RIG
