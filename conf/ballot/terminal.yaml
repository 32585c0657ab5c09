# Hardware: after each trial every evaluator in turn types y/n at the terminal; the key is
# not echoed and no vote is shown, so nobody sees another's vote.
kind: terminal
clear_screen: true    # clear the terminal before each evaluator's turn
