# Hardware: after each trial every evaluator in turn types y/n at the terminal; the key is
# not echoed and no vote is shown, so nobody sees another's vote.
defaults:
  - /schema/ballot/terminal@_here_
  - _self_
