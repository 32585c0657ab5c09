# Every evaluator votes on their own phone: the server prints one link (and QR code) per
# evaluator; the page shows the open trial (case and trial, never the checkpoint) and takes a
# success/failure vote, changeable until everyone has voted. For phones on the network:
# ballot.host=0.0.0.0. Knobs and defaults: diffusion_framework/eval/ballot.py (WebBallotConfig).
defaults:
  - /schema/ballot/web@_here_
  - _self_
